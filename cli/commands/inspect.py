"""``totalcap inspect FILE.bvh``: what a BVH file holds and how it plays on the humanoid.

``FILE`` may also be an AMC motion (its ASF skeleton found beside it,
:func:`totalcap.sim.formats.asf_amc.asf_beside`) or an ASF skeleton with ``--amc FILE.amc``.

Reports the joints, frames and frame rate, the detected (or given) unit and up axis,
the joint naming scheme (:func:`totalcap.sim.studio.joint_maps.match_scheme`: its score, the
runner-up), the mapping onto the 21 TotalCapture joints (and which are missing), the source
joints that are not mapped (``composed`` into a target bone, or ``dropped``), and the
kinematic playback quality of the retargeted motion (:func:`totalcap.sim.studio.sources.load_motion`,
60 fps, grounded) on the default humanoid:

* ``playback_max_error_mm``: largest distance between MuJoCo's joint positions
  (``xpos``, and the end-site sites) and the project's forward kinematics of the
  same motion, over all joints and frames (a builder / playback consistency check).
* ``ground_penetration_max_mm``: deepest point of any body segment below the floor.
* ``foot_skate_mm``: mean horizontal slide of the heel/toe points per contact phase, a point
  in contact where it stands on the floor (below 3 cm, slower than 1 m/s) or brushes it (below
  5 mm) (:func:`totalcap.sim.studio.playback.contact_foot_skate`).
* ``low_foot_slide_mm``: the same of the points below 3 cm at any horizontal speed
  (:func:`totalcap.sim.studio.playback.foot_skate`: it also counts a swing heel passing low).

The playback has ground contact (``--ground-contact on``, the default: the stance feet planted
on the floor, :func:`totalcap.sim.studio.ground_contact.plant_motion`; what it did, and where
the motion sits or kneels on the floor, under ``ground_contact``; ``off``: null). The
``source`` section says what :func:`totalcap.sim.studio.source_cleaning.clean_source` found in
the file's motion (leading reference frames, NaN, held and outlier frames, teleports, the frame
rate; ``lines``: one sentence per finding) and repaired before retargeting.

``--json`` prints one JSON object with those keys and ``joints, frames, fps, unit_m,
up_axis, scheme, scheme_score, runner_up, runner_up_score, mapped`` (TotalCapture joint ->
source joint), ``missing, unmapped, composed, dropped, retargetable``.

Any file that parses is reported, and the command exits 0: when no scheme fits its names (a
two-joint skeleton) or the given map finds no root, ``retargetable`` is false, ``reason`` says
why, and the playback keys are absent.

``--physics`` also plays the motion through the physics simulation
(:class:`totalcap.sim.studio.physics.PhysicsPlayback`, its own copy of the humanoid) and reports
*its* quality under the top-level keys ``tracking_error_mm`` (mean joint position
error against the re-grounded reference), ``fell``, ``foot_skate_mm`` (foot points within
1 cm of the floor count as in contact: the floor is real there, while the kinematic value
allows 3 cm for references whose feet hover or sink),
``ground_penetration_max_mm``, ``residual_force_mean_n`` (the kinematic values of the
last two move to ``kinematic_foot_skate_mm`` / ``kinematic_ground_penetration_max_mm``, and
``low_foot_slide_mm`` to ``kinematic_low_foot_slide_mm``),
with the whole summary under ``physics`` (``error`` when the motion is not trackable).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from totalcap.cli import options as opt
from totalcap.sim.core.errors import UserError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("file", type=opt.text, metavar="FILE.bvh",
                   help="BVH file to inspect (or an AMC motion with its ASF beside it, or an ASF with --amc)")
    p.add_argument("--amc", type=opt.text, metavar="FILE.amc", default=None,
                   help="the AMC motion of an ASF skeleton FILE")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.add_argument("--unit", type=opt.positive, metavar="M", default=None,
                   help="metres per file unit (default: detected from the skeleton height)")
    p.add_argument("--up", type=opt.text, metavar="AXIS", default=None,
                   help="the file's up axis: x, y, z, -y, -z (default: detected)")
    p.add_argument("--map", type=opt.text, metavar="FILE", default=None,
                   help="joint map file (JSON {TCJoint: SourceJoint} or two columns); default: detect the scheme")
    p.add_argument("--shape", default="default", help="humanoid body shape to play on (totalcap.sim.studio.humanoid.SUBJECT_SHAPES)")
    p.add_argument("--ground-contact", choices=("on", "off"), default="on",
                   help="plant the stance feet on the floor in kinematic playback (default on; "
                        "totalcap.sim.studio.ground_contact)")
    p.add_argument("--physics", action="store_true",
                   help="also play it through the physics simulation and report tracking, skate, penetration, residual")


def _playback_quality(hum, motion) -> tuple[float, float, np.ndarray]:
    """Play ``motion`` on the humanoid ``hum``: ``(largest distance in metres between a body or
    end site and the motion's forward kinematics, deepest ground penetration in mm, foot points
    (T, 4, 3) metres)``."""
    from totalcap.sim.studio.playback import body_positions, foot_points, ground_penetration, iter_playback

    sk = motion.skeleton
    pos, _ = motion.fk()
    bodies = list(hum.joint_names)
    b_idx = [sk.index(n) for n in bodies]
    ends = [e for e in sk.end_sites if e in sk.names]
    e_idx = [sk.index(e) for e in ends]
    e_sid = [hum.model.site(e).id for e in ends]
    err = pen = 0.0
    feet = np.empty((motion.num_frames, 4, 3))
    for i, d in iter_playback(hum, motion):
        err = max(err, float(np.abs(np.linalg.norm(body_positions(hum, d, bodies) - pos[i, b_idx], axis=1)).max()))
        if ends:
            err = max(err, float(np.linalg.norm(d.site_xpos[e_sid] - pos[i, e_idx], axis=1).max()))
        pen = max(pen, ground_penetration(hum, d))
        feet[i] = foot_points(hum, d)
    return err, pen, feet


def _read_source(path: Path, amc, unit_m: float | None, up: str | None):
    """``(BVHFile, Motion, file unit or None)`` of a BVH file or an ASF/AMC pair; UserError for a
    missing file, a bad --unit or --up."""
    from totalcap.sim.formats.asf_amc import parse_motion_file

    for f in (path, amc):
        if f is not None and not Path(f).is_file():
            raise UserError(f"no such file: {f}")
    if unit_m is not None and not unit_m > 0:
        raise UserError(f"--unit must be positive, got {unit_m}")
    bvh, file_unit = parse_motion_file(path, amc)
    try:
        src = bvh.to_motion(unit_m=unit_m if unit_m is not None else file_unit, up=up)
    except ValueError as e:   # an unknown --up axis
        raise UserError(str(e)) from None
    return bvh, src, file_unit


def _mapping_facts(src, joint_map: dict | None) -> dict:
    """The scheme keys of the report from the names alone (:func:`~totalcap.sim.studio.joint_maps.match_scheme`),
    with ``retargetable`` and ``reason`` when no built-in scheme fits and no map is given."""
    from totalcap.sim.core.topology import TC_JOINTS
    from totalcap.sim.studio.joint_maps import match_scheme

    m = match_scheme(src.skeleton)
    out = {"scheme": m.scheme if joint_map is None else "user", "scheme_score": round(m.score, 4),
           "runner_up": m.runner_up, "runner_up_score": round(m.runner_up_score, 4),
           "mapped": {j: m.mapped[j] for j in TC_JOINTS if j in m.mapped},
           "missing": [j for j in TC_JOINTS if j not in m.mapped], "unmapped": list(m.unmapped)}
    if joint_map is None and not m.usable:
        out.update(retargetable=False, reason=m.reason)
    return out


def _file_facts(path: Path, bvh, file_unit, src, unit_m: float | None, up: str | None) -> dict:
    """The report's keys about the file itself: format, joints, frames, fps, unit and up axis."""
    fps_src = 1.0 / bvh.frame_time if bvh.frame_time > 0 else float("nan")
    return {
        "file": str(path),
        "format": "asf_amc" if file_unit is not None else "bvh",
        "joints": list(bvh.names),
        "end_sites": list(bvh.end_sites),
        "frames": int(bvh.num_frames),
        "fps": round(float(fps_src), 6),
        "duration_s": round((bvh.num_frames - 1) * bvh.frame_time, 6),
        "unit_m": float(src.meta.get("unit_m", unit_m if unit_m is not None else float("nan"))),
        "unit_given": unit_m is not None,
        "up_axis": str(src.meta.get("up_axis", up)),
        "up_given": up is not None,
    }


def inspect_bvh(path, unit_m: float | None = None, up: str | None = None, joint_map: dict | None = None,
                shape=None, physics: bool = False, amc=None, ground_contact: bool = True) -> dict:
    """The facts ``totalcap inspect`` prints, as a JSON-ready dict (see the module docstring).

    ``path``: a BVH file, an AMC motion, or an ASF skeleton with its motion ``amc``.
    Units: ``unit_m`` metres per file unit, ``fps`` the file's frame rate, distances in mm.
    """
    from totalcap.sim.studio.humanoid import BodyShape, compile_humanoid
    from totalcap.sim.studio.playback import contact_foot_skate, foot_skate
    from totalcap.sim.studio.sources import load_motion
    from totalcap.sim.core.topology import TC_JOINTS

    path = Path(path)
    bvh, src, file_unit = _read_source(path, amc, unit_m, up)
    head = _file_facts(path, bvh, file_unit, src, unit_m, up)
    facts = _mapping_facts(src, joint_map)
    facts["source"] = _source_facts(src)
    if facts.get("retargetable") is False:
        return {**head, **facts}
    hum = compile_humanoid(shape or BodyShape(), floor=True)
    try:
        motion, rep = load_motion(src, hum.skeleton, joint_map=joint_map, ground_contact=hum if ground_contact else None)
    except UserError as e:     # a given map that finds no root, or names joints the target lacks
        return {**head, **facts, "retargetable": False, "reason": str(e)}
    err, pen, feet = _playback_quality(hum, motion)
    out = {
        **head,
        "retargetable": True,
        "scheme": rep.scheme,
        "scheme_score": facts["scheme_score"],
        "runner_up": facts["runner_up"],
        "runner_up_score": facts["runner_up_score"],
        "mapped": {j: rep.mapped[j] for j in TC_JOINTS if j in rep.mapped},
        "missing": [j for j in TC_JOINTS if j not in rep.mapped],
        "missing_end_sites": [j for j in rep.missing if j not in TC_JOINTS],
        "unmapped": [n for n in src.skeleton.names if n not in rep.mapped.values() and n not in src.skeleton.end_sites],
        "composed": dict(rep.composed),
        "dropped": list(rep.dropped),
        "root_scale": float(rep.scale),
        "humanoid": {"shape": hum.shape.name, "height_m": hum.shape.height, "mass_kg": hum.shape.mass},
        "playback_frames": int(motion.num_frames),
        "playback_fps": float(motion.fps),
        "playback_max_error_mm": err * 1000.0,
        "ground_penetration_max_mm": pen,
        "foot_skate_mm": contact_foot_skate(feet, motion.fps),
        "low_foot_slide_mm": foot_skate(feet, motion.fps),
        "source": facts["source"],
        "ground_contact": motion.meta.get("ground_contact"),
    }
    if physics:
        from totalcap.sim.studio.physics import physics_report

        phys = physics_report(compile_humanoid(hum.shape, floor=True), motion)
        out["kinematic_foot_skate_mm"] = out.pop("foot_skate_mm")
        out["kinematic_low_foot_slide_mm"] = out.pop("low_foot_slide_mm")
        out["kinematic_ground_penetration_max_mm"] = out.pop("ground_penetration_max_mm")
        out.update({k: phys[k] for k in ("tracking_error_mm", "fell", "foot_skate_mm", "ground_penetration_max_mm",
                                         "residual_force_mean_n")})
        out["physics"] = phys
    return out


def _source_facts(src) -> dict:
    """What :func:`totalcap.sim.studio.source_cleaning.clean_source` finds in the source motion (the
    ``source`` section: leading reference frames, NaN, held and outlier frames, teleports, the
    frame rate), with one line per finding under ``lines``."""
    from totalcap.sim.studio.source_cleaning import clean_source

    _, found = clean_source(src)
    return {**found.to_dict(), "lines": found.lines()}


def _source_lines(r: dict) -> list[str]:
    """The text of the ``source`` section."""
    if "source" not in r:
        return []
    return [f"  source ({r['source']['frames']} frames at {r['source']['fps']:g} Hz):"] + [
        f"    {ln}" for ln in r["source"]["lines"]]


def _ground_contact_lines(r: dict) -> list[str]:
    """The text of the ``ground_contact`` section (off: one line)."""
    g = r.get("ground_contact")
    if g is None:
        return ["    ground contact: off (the retargeted motion as it is)"]
    out = [f"    ground contact: stance feet planted (stance frames left {g['stance_frames'][0]}, right "
           f"{g['stance_frames'][1]}; root moved up to {g['root_shift_max_mm']:.0f} mm, a foot held up to "
           f"{g['pin_max_mm']:.0f} mm and turned up to {g['turn_max_deg']:.0f} deg, lifted up to "
           f"{g['lift_max_mm']:.0f} mm)"]
    for c in g["floor_contact"]:
        what = "sits on the floor (pelvis)" if c["part"] == "pelvis" else "kneels on the floor"
        out.append(f"    the motion {what} from {c['start_s']:.2f} to {c['end_s']:.2f} s: feet left as they are")
    return out


def _text(r: dict) -> str:
    joints = [j for j in r["joints"] if j not in r["end_sites"]]
    lines = [
        f"{r['file']}",
        f"  joints: {len(joints)} (+{len(r['end_sites'])} end sites): {' '.join(joints)}",
        f"  frames: {r['frames']} at {r['fps']:g} fps ({r['duration_s']:.2f} s)",
        f"  unit: {r['unit_m']:.6g} m per file unit "
        f"({'given' if r['unit_given'] else 'the ASF units' if r.get('format') == 'asf_amc' else 'detected'}); "
        f"up axis: {r['up_axis']} ({'given' if r['up_given'] else 'detected'})",
        f"  scheme: {r['scheme']} (names score {r['scheme_score']:.0%}; runner-up {r['runner_up'] or 'none'} "
        f"{r['runner_up_score']:.0%})",
        f"  mapping ({r['scheme']}): {len(r['mapped'])}/21 TotalCapture joints",
    ]
    for tc, s in r["mapped"].items():
        lines.append(f"    {tc:<14} <- {s}")
    lines.append(f"  missing: {', '.join(r['missing']) or 'none'}"
                 + (f" (end sites: {', '.join(r['missing_end_sites'])})" if r.get("missing_end_sites") else ""))
    if not r["retargetable"]:
        lines.append(f"  unmapped source joints: {', '.join(r['unmapped']) or 'none'}")
        lines.append(f"  cannot be retargeted: {r['reason']}")
        return "\n".join(lines)
    composed = [f"{s} (into {t})" for s, t in r["composed"].items()]
    lines.append(f"  composed source joints: {', '.join(composed) or 'none'}")
    lines.append(f"  dropped source joints: {', '.join(r['dropped']) or 'none'}")
    lines += _source_lines(r)
    h = r["humanoid"]
    lines += [
        f"  playback on the '{h['shape']}' humanoid ({h['height_m']:.2f} m, {h['mass_kg']:.0f} kg), "
        f"{r['playback_frames']} frames at {r['playback_fps']:g} fps:",
        f"    MuJoCo vs FK max error: {r['playback_max_error_mm']:.3g} mm",
    ]
    lines += _ground_contact_lines(r)
    k = "" if "physics" not in r else "kinematic_"
    lines += [f"    ground penetration max: {r[k + 'ground_penetration_max_mm']:.1f} mm",
              f"    foot skate: {r[k + 'foot_skate_mm']:.1f} mm per contact phase "
              f"(feet on the floor; {r[k + 'low_foot_slide_mm']:.1f} mm of points below 3 cm at any speed)"]
    if "physics" not in r:
        return "\n".join(lines)
    p = r["physics"]
    lines += [
        f"  physics playback ({p['frames']} frames, reference shifted {p['reference_shift_mm']:+.1f} mm to the floor):",
        f"    tracking error: {r['tracking_error_mm']:.1f} mm mean joint position error (max {p['tracking_error_max_mm']:.1f})",
        f"    fell: {'yes' if r['fell'] else 'no'}",
        f"    ground penetration max: {r['ground_penetration_max_mm']:.1f} mm",
        f"    foot skate: {r['foot_skate_mm']:.1f} mm per contact phase "
        "(heel/toe points of a foot on the floor, within 1 cm of it)",
        f"    reference stance feet planted on the floor: root shifted up to {p['plant_root_max_mm']:.1f} mm, "
        f"a foot up to {p['plant_foot_max_mm']:.1f} mm",
        f"    reference heels lifted off a glide: {p['heel_lift_frames']} frames, "
        f"up to {p['heel_lift_max_deg']:.0f} deg",
        f"    landings (the reference's steps): {p['landings']}; other touchdowns of the simulated feet "
        f"(bounces, brushes): {p['extra_touchdowns']}; frames with neither foot on the floor: {p['airborne_frames']}",
        f"    residual root force: {r['residual_force_mean_n']:.1f} N mean, {p['residual_force_max_n']:.1f} N max; "
        f"torque {p['residual_torque_mean_nm']:.1f} N m mean",
    ]
    if "error" in p:
        lines.append(f"    NOT TRACKABLE: {p['error']}")
    return "\n".join(lines)


def run(args) -> int:
    from totalcap.sim.studio.humanoid import SUBJECT_SHAPES

    joint_map = None
    if args.map:
        from totalcap.sim.studio.retarget import load_joint_map

        joint_map = load_joint_map(args.map)
    if args.shape not in SUBJECT_SHAPES:
        raise UserError(f"unknown --shape {args.shape!r}; choose from {', '.join(SUBJECT_SHAPES)}")
    r = inspect_bvh(args.file, unit_m=args.unit, up=args.up, joint_map=joint_map, shape=SUBJECT_SHAPES[args.shape],
                    physics=args.physics, ground_contact=args.ground_contact == "on", amc=args.amc)
    print(json.dumps(r, indent=2) if args.json else _text(r))
    return 0
