"""MPJPE and the paper-style result table.

MPJPE (FORMATS.md, "Evaluation conventions"): mean Euclidean joint error in **mm**,
absolute, no alignment, over the 21 Vicon joints (and the 16-joint subset others
use). Root-relative MPJPE subtracts each pose's root (Hips) first. Frames where a
prediction is NaN (the modality was unavailable) are left out and counted.
"""
from __future__ import annotations

import numpy as np

from totalcap.sim.core.topology import SEEN_SUBJECTS, SEQUENCE_TYPE_SHORT, TC_JOINTS, TC_JOINTS16

ROWS = ("pvh", "pvh_tsp", "imu", "imu_tsp", "fused_mean", "fused_dl")
OPTIONAL_ROWS = {"imu_rules": "imu"}
"""Rows a model gives only with the component they are the baseline of -> the row they follow in a
table: ``imu_rules``, Solved IMU with the rule bones, beside a learned bones model."""
ROW_TITLES = {"pvh": "3D PVH", "pvh_tsp": "3D PVH-TSP", "imu": "Solved IMU", "imu_tsp": "Solved IMU-TSP",
              "fused_mean": "Fused-Mean", "fused_dl": "Fused-DL", "imu_rules": "Solved IMU (rule bones)"}


def table_rows(available) -> tuple[str, ...]:
    """:data:`ROWS` and, each after the row it follows, the :data:`OPTIONAL_ROWS` among ``available``
    (row names): without them, exactly ROWS."""
    have = set(available)
    out: list[str] = []
    for r in ROWS:
        out.append(r)
        out += [o for o, after in OPTIONAL_ROWS.items() if after == r and o in have]
    return tuple(out)


def joint_errors(pred: np.ndarray, gt: np.ndarray, root_relative: bool = False) -> np.ndarray:
    """Per-frame, per-joint Euclidean error in metres ``(T, J)``; inputs ``(T, J, 3)`` metres."""
    pred = np.asarray(pred, float)
    gt = np.asarray(gt, float)
    if pred.shape != gt.shape:
        raise ValueError(f"prediction {pred.shape} and ground truth {gt.shape} differ")
    if root_relative:
        pred = pred - pred[:, :1]
        gt = gt - gt[:, :1]
    return np.linalg.norm(pred - gt, axis=-1)


def mpjpe_mm(pred: np.ndarray, gt: np.ndarray, joints: tuple[str, ...] = TC_JOINTS,
             root_relative: bool = False) -> tuple[float, int]:
    """(MPJPE in mm over the frames where ``pred`` is finite, number of such frames)."""
    e = joint_errors(pred, gt, root_relative)
    idx = [TC_JOINTS.index(j) for j in joints]
    e = e[:, idx]
    ok = np.all(np.isfinite(e), axis=1)
    if not ok.any():
        return float("nan"), 0
    return float(e[ok].mean() * 1000.0), int(ok.sum())


def column_of(key: str) -> tuple[str, str]:
    """'S4/walking2' -> ('W2', 'unseen'): the paper's column for a sequence (a ``root:`` prefix is ignored)."""
    subj, seq = key.rsplit(":", 1)[-1].split("/", 1)
    kind = seq.rstrip("0123456789").lower()
    num = seq[len(kind):]
    short = SEQUENCE_TYPE_SHORT.get(kind, kind[:3].upper()) + num
    return short, ("seen" if subj.upper() in SEEN_SUBJECTS else "unseen")


def format_table(results: dict, rows=None) -> str:
    """The paper's table: rows = methods, columns = (sequence type × seen/unseen) and the mean, mm.

    ``rows`` default: :func:`table_rows` of the rows in ``results``.

    ``results[row]["per_sequence"]`` maps ``"S1/walking2"`` to mm (None = unavailable);
    ``results[row]["mean"]`` is the frame-weighted mean. Unavailable rows print n/a.
    """
    rows = table_rows(results) if rows is None else rows
    cols: list[tuple[str, str]] = []
    for r in rows:
        for key in (results.get(r) or {}).get("per_sequence", {}):
            c = column_of(key)
            if c not in cols:
                cols.append(c)
    cols.sort(key=lambda c: (c[1] != "seen", c[0]))
    head = ["Approach"] + [f"{s}:{c}" for c, s in cols] + ["Mean"]
    lines = []
    for r in rows:
        res = results.get(r)
        cells = [ROW_TITLES.get(r, r)]
        for c in cols:
            vals = [v for k, v in ((res or {}).get("per_sequence") or {}).items()
                    if column_of(k) == c and v is not None and np.isfinite(v)]
            cells.append(f"{np.mean(vals):.1f}" if vals else "n/a")
        m = (res or {}).get("mean")
        cells.append(f"{m:.1f}" if m is not None and np.isfinite(m) else "n/a")
        lines.append(cells)
    widths = [max(len(str(x)) for x in col) for col in zip(head, *lines)]
    fmt = lambda cells: " | ".join(str(c).rjust(w) if i else str(c).ljust(w) for i, (c, w) in enumerate(zip(cells, widths)))
    sep = "-+-".join("-" * w for w in widths)
    return "\n".join([fmt(head), sep] + [fmt(c) for c in lines])


__all__ = ["ROWS", "OPTIONAL_ROWS", "ROW_TITLES", "table_rows", "joint_errors", "mpjpe_mm", "format_table", "column_of", "TC_JOINTS16"]
