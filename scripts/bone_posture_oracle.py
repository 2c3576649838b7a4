"""What the bones without a sensor cost when the sensored bones are exact, with and without the
subject's posture (:func:`totalcap.estimator.inertial.bone_posture`).

    .venv/bin/python scripts/bone_posture_oracle.py --data W/test_mocap_mesh_0 [--every 4] [--model bundled]

For every ``--every``-th sequence of every subject: the true global rotations of the 13 sensored
bones (``gt_skel_gbl_ori``) go through the rules, and through the model's learned bones, each
without and with the posture measured on the first second; forward kinematics with the subject's
skeleton of those frames gives the joints. Printed: the root-relative MPJPE (mm) over the frames
after the first second, and per joint.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path)
    ap.add_argument("--every", type=int, default=1, help="take every n-th sequence of each subject")
    ap.add_argument("--model", default="bundled", help="the model whose learned bones are used")
    a = ap.parse_args(argv)

    from totalcap.estimator.inertial import bone_posture, global_rotations, skeleton_from_frames
    from totalcap.estimator.model import TotalCaptureModel
    from totalcap.sim.core.skeleton import forward_kinematics, local_from_global
    from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS
    from totalcap.sim.formats.totalcapture import discover
    from totalcap.sim.preprocess.streams import load_clean_sequence

    bones = TotalCaptureModel.load(a.model).bones
    refs = discover(a.data)
    if not refs:
        print(f"{a.data}: no TotalCapture sequence found", file=sys.stderr)
        return 2
    errors: dict[str, list] = {}
    for subject in sorted({r.subject for r in refs}):
        for r in sorted((r for r in refs if r.subject == subject), key=lambda r: r.seq)[::a.every]:
            seq = load_clean_sequence(a.data, r.subject, r.seq, align="auto")
            if seq.gt_pos is None or seq.gt_ori is None:
                continue
            gp, go = np.asarray(seq.gt_pos, float), np.asarray(seq.gt_ori, float)
            calib = slice(0, int(round(float(seq.fps or 60.0))))
            skel = skeleton_from_frames(gp[calib], go[calib])
            known = {SENSOR_BONE[s]: go[:, TC_JOINTS.index(SENSOR_BONE[s])] for s in TC_SENSORS}
            tc = [skel.index(n) for n in TC_JOINTS]
            for name, b in (("rules", None), ("learned bones", bones)):
                posture = bone_posture(go[calib], skel, b)
                for tag, p in ((name, None), (name + " + posture", posture)):
                    G = global_rotations(known, skel, b, p)
                    pos = forward_kinematics(skel, gp[:, 0], local_from_global(skel, G))[0][:, tc]
                    e = np.linalg.norm((pos - pos[:, :1]) - (gp - gp[:, :1]), axis=-1)[calib.stop:] * 1000
                    errors.setdefault(tag, []).append(e)
    for tag, es in errors.items():
        e = np.concatenate(es)
        print(f"{tag:24s} {e.mean():5.1f} mm root-relative over {len(e)} frames")
        print("    " + ", ".join(f"{j} {x:.0f}" for j, x in zip(TC_JOINTS, e.mean(0))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
