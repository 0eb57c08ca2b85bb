"""The role-analysis dashboard (Dash + Plotly) over the replay traces under a recordings folder.

`create_app(root)` builds the app, `run_dashboard(root, host, port)` serves it (127.0.0.1 by
default). Modules: data (safe paths, cached per-recording arrays), projections (PCA / t-SNE /
UMAP, background fits, cache files next to the traces), figures (Plotly figures as dicts),
theme (colours), app (layout and callbacks). See docs/dashboard.md.
"""

from .app import create_app, run_dashboard

__all__ = ["create_app", "run_dashboard"]
