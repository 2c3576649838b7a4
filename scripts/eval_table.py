"""One markdown table from several `totalcap evaluate --json` files: the rows of the paper's table
down, one column per file (absolute MPJPE mm, root-relative in parentheses), the frames each
column is taken over at the bottom.

    .venv/bin/python scripts/eval_table.py "mesh test=W/eval_test_proc_mesh.json" \
        "capsule test=W/eval_test_proc_capsules.json" [--rel] [--targets]

``--targets`` adds, per column, whether Fused-DL is at least 20 % better than both single-modality
TSP rows (issue 25's criterion). ``--groups seen=S1,S2,S3 unseen=S4,S5`` splits one file into a
column per group and sequence name (the mean of those subjects' sequences) and the file's mean,
as in the README's table:

    .venv/bin/python scripts/eval_table.py "T=W/eval_test_proc_mesh.json" --groups seen=S1,S2,S3 unseen=S4,S5
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from totalcap.estimator.metrics import OPTIONAL_ROWS, ROW_TITLES, ROWS


def _load(spec: str) -> tuple[str, dict]:
    label, _, path = spec.rpartition("=")
    p = Path(path)
    try:
        doc = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        sys.exit(f"error: {p}: {e}")
    if "mpjpe_mm" not in doc:
        sys.exit(f"error: {p}: not a `totalcap evaluate --json` file (no mpjpe_mm)")
    return label or p.stem, doc


def _mean(doc: dict, metric: str, row: str):
    v = (doc.get(metric) or {}).get(row)
    return None if v is None else v.get("mean")


def _cell(doc: dict, row: str, rel: bool) -> str:
    a, r = _mean(doc, "mpjpe_mm", row), _mean(doc, "mpjpe_rel_mm", row)
    if a is None:
        return "–"
    return f"{a:.1f} ({r:.1f})" if rel and r is not None else f"{a:.1f}"


def table(cols: list[tuple[str, dict]], rel: bool = False, targets: bool = False) -> str:
    rows = list(ROWS) + [r for r in OPTIONAL_ROWS if any(_mean(d, "mpjpe_mm", r) is not None for _, d in cols)]
    out = ["| row | " + " | ".join(c for c, _ in cols) + " |", "|---|" + "---:|" * len(cols)]
    for r in rows:
        out.append(f"| {ROW_TITLES.get(r, r)} | " + " | ".join(_cell(d, r, rel) for _, d in cols) + " |")
    out.append("| frames | " + " | ".join(str(d.get("fair_frames", d.get("frames", "?"))) for _, d in cols) + " |")
    if targets:
        cells = []
        for _, d in cols:
            f, pv, im = (_mean(d, "mpjpe_mm", k) for k in ("fused_dl", "pvh_tsp", "imu_tsp"))
            gain = None if None in (f, pv, im) else 1 - f / min(pv, im)
            cells.append("–" if gain is None else f"{100 * gain:.0f} %")
        out.append("| Fused-DL better than the best TSP row by | " + " | ".join(cells) + " |")
    return "\n".join(out)


def grouped(doc: dict, groups: list[str]) -> str:
    """The rows of one evaluate JSON, a column per ``group`` × sequence name (the mean over its
    subjects' sequences), then the file's mean."""
    seqs = doc.get("sequences", {})
    spec = [(g, set(subs.split(","))) for g, _, subs in (x.partition("=") for x in groups)]
    names = sorted({k.split("/", 1)[1] for k in seqs})
    cols = [(g, subs, n) for g, subs in spec for n in names
            if any(k.split("/")[0] in subs and k.endswith("/" + n) for k in seqs)]
    out = ["| Approach | " + " | ".join(f"{g} {n}" for g, _, n in cols) + " | Mean |", "|---|" + "---:|" * (len(cols) + 1)]
    for r in ROWS:
        row = doc["mpjpe_mm"].get(r)
        if row is None:
            continue
        cells = []
        for g, subs, n in cols:
            vals = [v for k, v in row["per_sequence"].items() if k.split("/")[0] in subs and k.endswith("/" + n)]
            cells.append(f"{sum(vals) / len(vals):.1f}" if vals else "–")
        out.append(f"| {ROW_TITLES.get(r, r)} | " + " | ".join(cells) + f" | {row['mean']:.1f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("columns", nargs="+", metavar="LABEL=EVAL.json")
    ap.add_argument("--rel", action="store_true", help="root-relative MPJPE in parentheses")
    ap.add_argument("--targets", action="store_true", help="Fused-DL's gain over the best TSP row")
    ap.add_argument("--groups", nargs="+", metavar="NAME=S1,S2", help="one file: a column per group × sequence")
    a = ap.parse_args(argv)
    cols = [_load(s) for s in a.columns]
    if a.groups:
        if len(cols) != 1:
            sys.exit("error: --groups takes one evaluate JSON")
        print(grouped(cols[0][1], a.groups))
        return 0
    print(table(cols, a.rel, a.targets))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
