"""Which IMU error source costs the inertial branch most: root-relative MPJPE vs each noise term.

    python scripts/imu_noise_terms.py [--seconds 15] [--scales 0 1 3] [--out docs/imu_noise_terms.png]

For each unseen subject (the generator's S4 and S5 shapes, :func:`totalcap.sim.studio.generate.subject_shape`)
and one motion per sequence type (the procedural library's ``walking2``, ``freestyle3``,
``acting3`` when :mod:`totalcap.sim.studio.motions` provides them, else the BVH clips in ``../shared/data/bvh``),
the motion is played on the MuJoCo humanoid and read by :class:`totalcap.sim.studio.imu.ImuSimulator` exactly
as the generator does (ground truth = MuJoCo body frames), without rendering. The inertial
branch (:func:`totalcap.estimator.inertial.estimate_sequence`, ground-truth root, calibration from
the ground truth of the first second, skeleton from the same frames) then gives the
root-relative MPJPE over the 21 joints.

Each term of :class:`totalcap.sim.studio.imu.ImuErrorModel` is switched on alone, on top of the 'none' preset,
at ``scale`` times its 'xsens' value; the curve at scale 0 is the noise-free floor (the
unsensored-bone rule). The full 'xsens' and 'harsh' presets are printed as well, with three
calibrations: the simulator's files (only meaningful for motions that start with the T-pose
hold), the ground truth of the first second, and the T-pose alone with the knee-hinge heading
(a user's recording).
"""
from __future__ import annotations

import argparse
import sys
import warnings
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
BVH = ROOT.parent / "shared" / "data" / "bvh"

X = None  # the 'xsens' preset, set in main()


def terms():
    """term -> function(scale) giving the ImuErrorModel fields to set on top of 'none'."""
    x = X
    return {
        "orientation tilt": lambda s: dict(ori_tilt_deg=s * x.ori_tilt_deg),
        "heading offset": lambda s: dict(ori_heading_deg=s * x.ori_heading_deg),
        "heading drift": lambda s: dict(ori_heading_drift_deg=s * x.ori_heading_drift_deg),
        "magnetic disturbance": lambda s: dict(mag_disturbance=s * x.mag_disturbance,
                                               mag_heading_gain=x.mag_heading_gain if s else 0.0),
        "mount misalignment": lambda s: dict(mount_misalign_deg=s * x.mount_misalign_deg),
        "soft tissue": lambda s: dict(soft_tissue_scale=s * x.soft_tissue_scale),
        "packet loss": lambda s: dict(packet_loss=min(0.5, s * x.packet_loss), packet_loss_burst=x.packet_loss_burst),
        "time offset": lambda s: dict(time_offset_s=(s * x.time_offset_s[0], s * x.time_offset_s[1])),
        "acc/gyro/mag noise": lambda s: dict(acc_noise_ug=s * x.acc_noise_ug, acc_bias_mps2=s * x.acc_bias_mps2,
                                             gyro_noise_dps=s * x.gyro_noise_dps, gyro_bias_dps=s * x.gyro_bias_dps,
                                             mag_noise_mgauss=s * x.mag_noise_mgauss),
    }


def motions_for(skel, seconds, seed):
    """{sequence type: Motion} on ``skel``: the procedural test sequences (walking2, freestyle3,
    acting3) if :mod:`totalcap.sim.studio.motions` provides them, else BVH clips retargeted onto ``skel``."""
    names = {"walking": "walking2", "freestyle": "freestyle3", "acting": "acting3"}
    from totalcap.sim.studio.sources import load_motion

    try:
        from totalcap.sim.studio import motions  # noqa: F401  (the procedural library, if present)

        return ({k: load_motion(f"procedural:{n}", skel, seed=seed, seconds=seconds)[0] for k, n in names.items()},
                "procedural library")
    except ImportError:
        pass
    clips = {"walking": "bandai_walk_normal_001.bvh", "acting": "bandai_punch_normal_001.bvh",
             "freestyle": "bandai_respond_normal_001.bvh"}
    out = {kind: load_motion(BVH / f, skel)[0] for kind, f in clips.items() if (BVH / f).is_file()}
    if not out:
        raise SystemExit("no motions: totalcap.sim.studio.motions.library is not available and ../shared/data/bvh is absent")
    return out, "BVH clips (totalcap.sim.studio.motions.library not available; they do not start with the T-pose)"


def simulate(hum, motion, em, seed):
    """One sequence as the generator would write it, in memory (a Sequence-like namespace)."""
    from totalcap.estimator.inertial import calibration_from_vicon
    from totalcap.sim.formats.totalcapture import ImuData
    from totalcap.sim.studio.imu import ImuSimulator
    from totalcap.sim.studio.playback import iter_playback
    from totalcap.sim.core.topology import TC_JOINTS

    sim = ImuSimulator(hum, em, np.random.default_rng(seed))
    body = np.array([hum.body_ids[j] for j in TC_JOINTS])
    Q, A, G, M, V, P, O = [], [], [], [], [], [], []
    for _, d in iter_playback(hum, motion):
        f = sim.step(d)
        Q.append(f.quat.copy()); A.append(f.acc.copy()); G.append(f.gyro.copy()); M.append(f.mag.copy())
        V.append(f.valid.copy()); P.append(d.xpos[body].copy()); O.append(d.xquat[body].copy())
    q_ref, q_ib = calibration_from_vicon(*sim.calibration())
    imu = ImuData(tuple(sim.sensors), np.array(Q), np.array(A), np.array(G), np.array(M), np.array(V))
    return SimpleNamespace(imu=imu, gt_pos=np.array(P), gt_ori=np.array(O), calib_ref=q_ref, calib_bone=q_ib,
                           bvh_path=None, fps=60.0, manifest=None)


def mpjpe(seq, **kw) -> float:
    from totalcap.estimator.inertial import estimate_sequence

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return estimate_sequence(seq, **kw).errors["mpjpe_rel_mm"]


def main(argv=None) -> int:
    global X
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each procedural motion, s")
    ap.add_argument("--scales", type=float, nargs="+", default=[0.0, 1.0, 3.0, 10.0],
                    help="multiples of each term's 'xsens' value")
    ap.add_argument("--subjects", type=int, nargs="+", default=[4, 5], help="generator subject indices")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=str(ROOT / "docs" / "imu_noise_terms.png"))
    args = ap.parse_args(argv)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from totalcap.sim.core.errors import atomic_path
    from totalcap.sim.studio.generate import GenerateConfig, subject_shape
    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.imu import IMU_PRESETS

    X = IMU_PRESETS["xsens"]
    base = IMU_PRESETS["none"]
    cfg = GenerateConfig(seed=args.seed, seconds=args.seconds)
    cases = []
    for si in args.subjects:
        shape = subject_shape(cfg, si)
        hum = compile_humanoid(shape, floor=False)
        mots, source = motions_for(hum.skeleton, args.seconds, args.seed + si)
        for kind, m in mots.items():
            cases.append((f"S{si}", kind, hum, m))
    print(f"{len(cases)} sequences ({source}), {sum(c[3].num_frames for c in cases)} frames in all")

    # full presets, three calibrations
    print("\nroot-relative MPJPE, mm (ground-truth root), 21 joints")
    print(f"{'preset':8s} {'subject':8s} {'type':10s} {'files':>8s} {'GT 1 s':>8s} {'T-pose':>8s}")
    table = {}
    for preset in ("none", "xsens", "harsh"):
        for k, (subj, kind, hum, m) in enumerate(cases):
            seq = simulate(hum, m, IMU_PRESETS[preset], 1000 + k)
            row = (mpjpe(seq, calibration="files"), mpjpe(seq, calibration="pose"), mpjpe_user(seq))
            table[(preset, subj, kind)] = row
            print(f"{preset:8s} {subj:8s} {kind:10s} " + " ".join(f"{v:8.1f}" for v in row), flush=True)
        for kind in sorted({c[1] for c in cases}):
            rows = np.array([v for (p, s, k), v in table.items() if p == preset and k == kind])
            print(f"{preset:8s} {'mean':8s} {kind:10s} " + " ".join(f"{v:8.1f}" for v in rows.mean(0)))

    # one term at a time (scale 0 is the same noise-free sequence for every term)
    floor = {}
    res = {}
    for name, fields in terms().items():
        res[name] = []
        for s in args.scales:
            if s == 0 and floor:
                res[name].append(floor[0])
                continue
            em = replace(base, **fields(s))
            errs = [mpjpe(simulate(hum, m, em, 2000 + k), calibration="pose") for k, (_, _, hum, m) in enumerate(cases)]
            res[name].append(float(np.mean(errs)))
            if s == 0:
                floor[0] = res[name][-1]
        print(f"{name:22s} " + " ".join(f"x{s:g}: {v:6.1f} mm" for s, v in zip(args.scales, res[name])), flush=True)
    i1 = args.scales.index(1.0) if 1.0 in args.scales else -1
    rank = sorted(res, key=lambda n: res[n][i1] - res[n][0], reverse=True)
    print("\ncost at the 'xsens' level (MPJPE − noise-free floor):")
    for n in rank:
        print(f"  {n:22s} {res[n][i1] - res[n][0]:+6.1f} mm")

    fig, ax = plt.subplots(figsize=(7.5, 4.5), dpi=120)
    for n in rank:
        ax.plot(args.scales, res[n], marker="o", label=n)
    xs = float(np.mean([table[("xsens", c[0], c[1])][1] for c in cases]))
    ax.axhline(xs, color="k", ls="--", lw=1, label=f"all terms, 'xsens' preset ({xs:.1f} mm)")
    ax.set_xlabel("term scale (× its 'xsens' preset value, others off)")
    ax.set_ylabel("root-relative MPJPE, mm")
    ax.set_title(f"Inertial branch error by IMU error source ({len(cases)} unseen-subject sequences)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    out = Path(args.out)
    with atomic_path(out, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    out.chmod(0o644)
    print(f"wrote {out}")
    return 0


def mpjpe_user(seq):
    """A user's recording: no ground-truth orientations, no calibration files; T-pose calibration with
    the knee-hinge heading, facing the ground truth's initial heading (the world's frame is
    otherwise arbitrary), and the subject's skeleton measured on the first second."""
    from totalcap.estimator.inertial import skeleton_from_frames
    from totalcap.sim.core import conventions as cv

    skel = skeleton_from_frames(seq.gt_pos[:60], seq.gt_ori[:60])
    R = cv.quat_to_mat(seq.gt_ori[0, 0])
    facing = float(np.arctan2(R[1, 0], R[0, 0]))              # the pelvis' heading at the hold
    user = SimpleNamespace(**{**vars(seq), "gt_ori": None, "calib_ref": None, "calib_bone": None})
    return mpjpe(user, calibration="pose", facing=facing, skeleton=skel)


if __name__ == "__main__":
    sys.exit(main())
