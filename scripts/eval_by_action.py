"""Per motion class: the mean over clips of each row of `totalcap evaluate --json` files, the class
read from the source clip each generated sequence was played from (its dataset's manifest).

    .venv/bin/python scripts/eval_by_action.py --eval W/eval_bundled_test_mocap_mesh.json \
        --data W/test_mocap_mesh_0 W/test_mocap_mesh_1

An HDM05 clip ``HDM_mm_kickLFront1Reps_019_120.amc`` is of class ``kickLFront`` (actor, repetition
descriptor, take and frame rate dropped); another source's class is its file name without the suffix.
Prints a markdown table: clips, then each row's mean absolute MPJPE (mm), Solved IMU-TSP with its
root-relative figure in parentheses.
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from collections import defaultdict
from pathlib import Path

HDM05_CLIP = re.compile(r"^HDM_[a-z]+_(?P<action>[A-Za-z]+)(\d[A-Za-z0-9]*)?_\d+_\d+$")
COLUMNS = (("pvh", "3D PVH"), ("pvh_tsp", "3D PVH-TSP"), ("imu_tsp", "Solved IMU-TSP"), ("fused_dl", "Fused-DL"))


def motion_class(source: str) -> str:
    """The motion class of a source clip path (see the module docstring)."""
    stem = Path(source).stem
    m = HDM05_CLIP.match(stem)
    return m.group("action") if m else stem


def sequence_classes(roots) -> dict[str, str]:
    """``{"S60/acting1": class}`` from each dataset root's ``manifest.json`` shards."""
    out = {}
    for root in roots:
        p = Path(root) / "manifest.json"
        try:
            shards = json.loads(p.read_text())["shards"]
        except (OSError, json.JSONDecodeError, KeyError) as e:
            raise SystemExit(f"{p}: not a generated dataset's manifest ({e})")
        for key, shard in shards.items():
            if shard.get("source"):
                out[key] = motion_class(shard["source"])
    return out


def table(doc: dict, classes: dict[str, str]) -> str:
    groups: dict[str, list[str]] = defaultdict(list)
    for key in doc["mpjpe_mm"]["fused_dl"]["per_sequence"]:
        groups[classes.get(key, "?")].append(key)
    lines = ["| class | clips | " + " | ".join(t for _, t in COLUMNS) + " |",
             "|---|---:|" + "---:|" * len(COLUMNS)]
    for name in sorted(groups):
        keys = groups[name]
        cells = []
        for row, _ in COLUMNS:
            if row not in doc["mpjpe_mm"]:
                cells.append("–")
                continue
            mean = lambda d: sum(d["per_sequence"][k] for k in keys) / len(keys)  # noqa: E731
            cell = f"{mean(doc['mpjpe_mm'][row]):.0f}"
            if row == "imu_tsp" and row in doc.get("mpjpe_rel_mm", {}):
                cell += f" ({mean(doc['mpjpe_rel_mm'][row]):.0f})"
            cells.append(cell)
        lines.append(f"| {name} | {len(keys)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", required=True, type=Path, help="a `totalcap evaluate --json` file")
    ap.add_argument("--data", required=True, nargs="+", type=Path, help="the dataset roots it was run on")
    a = ap.parse_args(argv)
    try:
        doc = json.loads(a.eval.read_text())
    except (OSError, json.JSONDecodeError) as e:
        print(f"{a.eval}: {e}", file=sys.stderr)
        return 2
    print(table(doc, sequence_classes(a.data)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
