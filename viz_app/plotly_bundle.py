"""plotly.js's cartesian partial bundle (scatter, bar, heatmap: every trace this dashboard draws),
fetched once per virtualenv from the npm registry at the version of Dash's own full bundle.

    python -m viz_app.plotly_bundle fetch     (the Makefile runs it when it sets up .venv)
    python -m viz_app.plotly_bundle where     (the bundle the dashboard serves by default)

The page parses 1.5 MB of script instead of 4.8 MB before its first plot: measured with `mcrr
bench dashboard --browser` (docs/dashboard.md), first plot 2.0 s instead of 2.7-2.9 s. The file
lives in the virtualenv, not in git; without it (no npm, no network) the dashboard serves
Dash's full bundle, so nothing depends on the fetch succeeding.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

PACKAGE = "plotly.js-cartesian-dist-min"
FILE = "plotly-cartesian.min.js"
_VERSION = re.compile(
    rb"plotly\.js (?:\([^)]*\) )?v(\d+\.\d+\.\d+)"
)  # "plotly.js v4.1.1", "plotly.js (cartesian - minified) v4.1.1"


def bundle_version(path: Path) -> str | None:
    """The plotly.js version a bundle's header names, or None."""
    try:
        with open(path, "rb") as f:
            m = _VERSION.search(f.read(2048))
    except OSError:
        return None
    return m.group(1).decode() if m else None


def dash_plotly_version() -> str | None:
    """The version of the full plotly.js that Dash serves (plotly's package data)."""
    import plotly

    return bundle_version(Path(plotly.__file__).parent / "package_data" / "plotly.min.js")


def default_path() -> Path:
    """Where `fetch` puts the bundle: this virtualenv's share/ folder."""
    return Path(sys.prefix) / "share" / "mcrr-role-studio" / FILE


def installed_bundle() -> Path | None:
    """The fetched bundle when it is there and of Dash's plotly.js version, else None."""
    path = default_path()
    version = dash_plotly_version()
    return path if path.is_file() and version and bundle_version(path) == version else None


def fetch(dest: Path | None = None) -> Path:
    """`npm pack` the partial bundle of Dash's plotly.js version and keep its one script."""
    version = dash_plotly_version()
    if not version:
        raise RuntimeError("the plotly package's plotly.min.js names no version")
    dest = dest or default_path()
    npm = shutil.which("npm")
    if not npm:
        raise RuntimeError("npm is not installed")
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [npm, "pack", f"{PACKAGE}@{version}", "--silent"], cwd=tmp, check=True, capture_output=True, timeout=300
        )
        (tgz,) = Path(tmp).glob("*.tgz")
        with tarfile.open(tgz) as tar:
            member = tar.getmember(f"package/{FILE}")
            if not member.isfile():
                raise RuntimeError(f"{tgz.name}: package/{FILE} is not a file")
            data = tar.extractfile(member).read()
        got = _VERSION.search(data[:2048])
        if not got or got.group(1).decode() != version:
            raise RuntimeError(f"{tgz.name}: {FILE} is not plotly.js v{version}")
    dest.parent.mkdir(parents=True, exist_ok=True)
    part = dest.with_suffix(".part")
    part.write_bytes(data)
    part.replace(dest)
    return dest


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if args == ["fetch"]:
        try:
            path = fetch()
        except (RuntimeError, OSError, subprocess.SubprocessError, tarfile.TarError, ValueError) as e:
            print(f"plotly.js partial bundle not fetched ({e}); the dashboard serves Dash's full bundle")
            return 0  # optional: never fails a setup
        print(f"plotly.js partial bundle: {path}")
        return 0
    if args == ["where"]:
        print(installed_bundle() or "none: Dash's full bundle")
        return 0
    print("usage: python -m viz_app.plotly_bundle fetch|where", file=sys.stderr)
    return 2


if __name__ == "__main__":
    raise SystemExit(main())
