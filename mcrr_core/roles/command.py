"""`mcrr roles PATH... [--window W] [--sliding W] [--match] [--json] [--csv FILE] [--cluster-on S]`:
role profiles of replay traces, as tables, JSON lines or CSV; roles matched across recordings.

PATH is a trace file or a folder (every *.trace.safetensors under it).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np


def add_roles_command(sub) -> None:
    s = sub.add_parser(
        "roles", help="what each role cluster of a replay does: profiles, names, roles matched across recordings"
    )
    s.add_argument("paths", nargs="+", metavar="PATH", help="trace files or folders of traces")
    s.add_argument("--window", default="all", help="all | early | middle | late (thirds) | START:STOP steps")
    s.add_argument("--sliding", type=int, metavar="W", help="profiles over a sliding window of W steps instead")
    s.add_argument("--stride", type=int, help="with --sliding: steps between windows (default W)")
    s.add_argument(
        "--match",
        action="store_true",
        help="match the clusters of the recordings to the first's (Hungarian): pairs, distance, profile differences",
    )
    s.add_argument(
        "--match-on",
        choices=["auto", "centroid", "profile"],
        default="auto",
        help="centroid distance in the role space (one checkpoint) or standardised profiles "
        "(auto: centroid when the recordings share a checkpoint and clustered space)",
    )
    s.add_argument(
        "--cluster-on",
        choices=["role", "embedding"],
        help="re-cluster the traces on z (role) or e (embedding) first, instead of their cluster_step",
    )
    s.add_argument(
        "--silhouette",
        action="store_true",
        help="print the mean per-step silhouette of clusters made on e and on z, in the clustered "
        "space and in the PCA plane of the shown vector",
    )
    s.add_argument("--json", action="store_true", help="one JSON object per line per (recording, cluster)")
    s.add_argument("--csv", metavar="FILE", help="also write one row per (recording, window, cluster)")
    s.set_defaults(func=cmd_roles)


def trace_paths(paths) -> list[Path]:
    from ..replay.trace import TRACE_SUFFIX

    out = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(x for x in p.rglob(f"*{TRACE_SUFFIX}") if x.is_file())
            if not found:
                raise ValueError(f"{p}: no {TRACE_SUFFIX} files in this folder")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise ValueError(f"{p}: no such trace file or folder")
    return out


def reclustered(trace, on: str):
    """The trace's labels re-made on `on` (role | embedding), without a new replay."""
    from ..replay.role_clusters import cluster_trace

    labels, _ = cluster_trace(
        trace.arrays, on, int(trace.header.get("n_clusters") or 3), seed=int(trace.header.get("seed") or 0)
    )
    return labels


def silhouette_rows(trace) -> list[dict]:
    """Mean per-step silhouette of labels clustered on e and on z, in the clustered space and in
    the PCA plane of the shown vector (z; e without a role encoder)."""
    from .profile import recording_id
    from .space import SPACE_SYMBOL, mean_silhouette, pca_plane, shown_space

    a = trace.arrays
    T, N = a["action"].shape
    alive = a["unit_alive"][:T, :N].astype(bool)
    shown = shown_space(a)
    plane = pca_plane(a[shown], alive)
    rows = []
    for on in ("embedding", "role"):
        if a[on].shape[-1] == 0:
            continue
        labels = reclustered(trace, on)
        rows.append(
            {
                "recording": recording_id(trace.header),
                "task": trace.header.get("task"),
                "clustered_on": SPACE_SYMBOL[on],
                "silhouette_clustered_space": mean_silhouette(a[on], labels),
                "silhouette_pca_plane": mean_silhouette(plane, labels),
                "plane": f"PCA of {SPACE_SYMBOL[shown]}",
                "steps": T,
            }
        )
    return rows


def silhouette_summary(rows: list[dict]) -> str:
    """Markdown: per (checkpoint/task, clustered on) the mean over its recordings."""
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        key = ("/".join(r["recording"].split("/")[:2]), r["clustered_on"])
        groups.setdefault(key, []).append(r)
    lines = [
        "| checkpoint/task | episodes | clustered on | silhouette in the clustered space | in the PCA plane of z |",
        "|---|---|---|---|---|",
    ]
    for (rec, on), rs in groups.items():
        a = np.nanmean([r["silhouette_clustered_space"] for r in rs])
        b = np.nanmean([r["silhouette_pca_plane"] for r in rs])
        lines.append(f"| {rec} | {len(rs)} | {on} | {a:.2f} | {b:.2f} |")
    return "\n".join(lines)


def cmd_roles(args) -> int:
    from ..replay.trace import load_trace
    from .matching import match_recordings
    from .profile import parse_window, profile_windows, sliding_profiles
    from .table import match_markdown, role_table_markdown, write_csv

    window = parse_window(args.window)
    traces = [load_trace(p) for p in trace_paths(args.paths)]
    if args.silhouette:
        rows = [r for tr in traces for r in silhouette_rows(tr)]
        for r in rows:
            if args.json:
                print(json.dumps(r))
            else:
                print(
                    f"{r['recording']:40s} clustered on {r['clustered_on']}: silhouette "
                    f"{r['silhouette_clustered_space']:.3f} in {r['clustered_on']}, "
                    f"{r['silhouette_pca_plane']:.3f} in the {r['plane']} plane ({r['steps']} steps)"
                )
        if not args.json:
            print(silhouette_summary(rows))
        return 0
    per_trace = []
    for tr in traces:
        labels = reclustered(tr, args.cluster_on) if args.cluster_on else None
        if args.sliding:
            per_trace.append(sliding_profiles(tr, args.sliding, args.stride, labels=labels))
        else:
            per_trace.append(profile_windows(tr, [window], labels=labels))
        if labels is not None:
            for rr in per_trace[-1]:
                rr.cluster_on = args.cluster_on
    match = None
    if args.match:
        if len(traces) < 2:
            raise ValueError("mcrr roles --match: give two or more recordings")
        match = match_recordings(
            [rs[0] if not args.sliding else profile_windows(tr, ["all"])[0] for rs, tr in zip(per_trace, traces)],
            method=args.match_on,
        )
    rows = []
    for j, rs in enumerate(per_trace):
        for rr in rs:
            for d in rr.as_dicts():
                if match is not None:
                    d["global_role"] = match.global_role(j, d["cluster"])
                rows.append(d)
    if args.json:
        for d in rows:
            print(json.dumps(d))
        if match is not None:
            for p in match.pairs:
                print(json.dumps(p.as_dict()))
    else:
        for rs in per_trace:
            for rr in rs:
                print(role_table_markdown(rr, transitions=not args.sliding))
        if match is not None:
            print(match_markdown(match))
    if args.csv:
        write_csv(rows, args.csv)
        print(f"wrote {len(rows)} rows to {args.csv}", file=sys.stderr)
    return 0
