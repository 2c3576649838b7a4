"""``totalcap replay``: the studio plays a recording's Vicon ground truth (see :mod:`totalcap.sim.studio.replay`)."""
from __future__ import annotations

from totalcap.cli import options as opt
from totalcap.cli.commands.generate import _resolution


def add_arguments(p) -> None:
    p.add_argument("--data", type=opt.text, required=True, metavar="DIR",
                   help="the recording (TotalCapture layout: ground truth and IMU files; no video needed)")
    p.add_argument("--out", type=opt.text, required=True, metavar="DIR",
                   help="the dataset written: simulated mattes and IMUs, the real IMU stream and ground truth")
    p.add_argument("--resolution", type=_resolution, default=(480, 270), metavar="WxH",
                   help="matte resolution (default 480x270; the recording's rig is scaled to it)")
    p.add_argument("--physics", action="store_true",
                   help="physics playback (floor contact) instead of kinematic; an untrackable sequence falls "
                        "back to kinematic with a warning")
    p.add_argument("--imu-noise", type=opt.text, default="xsens", metavar="none|xsens|harsh|PRESET.json",
                   help="error model of the simulated IMUs (default xsens)")
    p.add_argument("--matte-noise", choices=("none", "default", "harsh"), default="default")
    p.add_argument("--seed", type=opt.seed, default=0)
    p.add_argument("--body", choices=("mesh", "capsules"), default="mesh",
                   help="the visible body of the mattes: 'mesh', the skinned mesh fitted to each sequence's bone "
                        "lengths (recorded in the manifest), or 'capsules', the capsule mannequin (default mesh)")
    p.add_argument("--garments", choices=("on", "off"), default="on",
                   help="with the mesh body, clothes and hair drawn from the seed and the subject (default on)")
    p.add_argument("--subjects", type=opt.text, metavar="LIST", help="only these subjects, e.g. S5")
    p.add_argument("--sequences", type=opt.text, metavar="LIST", help="only these sequences, e.g. acting3")


def imu_noise_option(value: str):
    """``--imu-noise``: a preset name or a preset file (:func:`totalcap.sim.studio.imu.read_imu_preset`)."""
    from pathlib import Path

    from totalcap.sim.core.errors import UserError
    from totalcap.sim.studio.imu import IMU_PRESETS, read_imu_preset

    if value in IMU_PRESETS:
        return value
    if not Path(value).is_file():
        raise UserError(f"--imu-noise {value!r}: neither {', '.join(IMU_PRESETS)} nor a preset file")
    return read_imu_preset(value)


def _names(text: str | None) -> tuple | None:
    return None if text is None else tuple(s.strip().lower() for s in text.split(",") if s.strip())


def run(args) -> int:
    from pathlib import Path

    from totalcap.sim.core.errors import UserError
    from totalcap.sim.studio.replay import ReplayConfig, replay_dataset

    if not Path(args.data).is_dir():
        raise UserError(f"--data {args.data}: not a directory")
    if Path(args.out).resolve() == Path(args.data).resolve():
        raise UserError("--out must differ from --data (the recording is copied, never changed)")
    cfg = ReplayConfig(data=args.data, out=args.out, resolution=tuple(args.resolution), physics=args.physics,
                       imu_noise=imu_noise_option(args.imu_noise), matte_noise=args.matte_noise, seed=args.seed,
                       subjects=_names(args.subjects), sequences=_names(args.sequences), body=args.body,
                       garments=args.garments == "on")
    man = replay_dataset(cfg)
    print(f"{args.out}: {len(man['shards'])} sequence(s) replayed, {len(man['skipped'])} skipped; "
          f"real: {', '.join(k for k, v in man['modalities'].items() if v == 'real')}; "
          f"simulated: {', '.join(k for k, v in man['modalities'].items() if v == 'simulated')}")
    return 0
