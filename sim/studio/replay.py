"""Replay a recording's Vicon ground truth in the studio: simulated mattes and IMUs for real motion.

A TotalCapture download often holds only the IMU stream and the Vicon ground truth (the video
archives are the largest part). :func:`replay_dataset` plays each sequence's ground truth on a
humanoid with that subject's bone lengths and writes a dataset in the layout holding:

* the ground truth, the **real** IMU stream, its calibration files and the BVH, copied byte for
  byte (their original names);
* simulated mattes for every camera of the recording's rig (``calibration.cal``, scaled to the
  matte resolution; the default rig when the recording has none), written as
  ``calibration.cal`` at that resolution; the body seen is the skinned mesh fitted to the
  sequence's bone lengths and a mass of 22 kg/m² × height² (``ReplayConfig.body``, as
  ``generate --body``; the sex is not known and taken as male), dressed by a garment layer drawn
  from the seed and the subject (the same clothes in all its sequences), or the capsule mannequin;
* a simulated IMU stream (:func:`totalcap.sim.formats.layout.simulated_sensors_name`, the
  ``.sensors`` format under a name the readers do not take for the real stream), the sensors
  mounted as the recording's ``calib_imu_bone`` says (else the default mounts) and the Xsens
  global heading of its ``calib_imu_ref`` (else 0);
* ``manifest.json`` (``format`` :data:`REPLAY_FORMAT`) saying which modality is real and which
  simulated (``modalities``), the source manifest's reader keys (quaternion order, conventions),
  the bone-frame convention the copied ``gt_skel_gbl_ori.txt`` was read in (``gt_ori_convention``),
  the lost IMU samples it listed, and per sequence how well the replayed body follows the
  ground-truth positions.

The replay (:func:`replay_motion`): root = the ground-truth Hips position, every joint's global
rotation = the ground-truth one (internal frame, rest = identity, as
:func:`totalcap.sim.formats.totalcapture.read_sequence_files` converts it), end sites turned with
their parent; bone lengths = the median ground-truth joint distances
(:func:`subject_skeleton`). Kinematic by default; ``physics=True`` tracks it with floor contact
(:mod:`totalcap.sim.studio.physics`), falling back to kinematic with a warning in the record.

Conventions: metres, seconds, Z-up world, quaternions w x y z (:mod:`totalcap.sim.core.conventions`).
"""
from __future__ import annotations

import json
import math
import shutil
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import UserError, atomic_write_text
from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton, local_from_global
from totalcap.sim.core.topology import TC_JOINTS, TC_PARENTS, TC_SENSORS, default_skeleton
from totalcap.sim.formats import layout

REPLAY_FORMAT = "totalcap-replay/1"
_COPIED_MANIFEST_KEYS_DROPPED = ("format", "generator", "shards", "planned", "files", "skipped", "config",
                                 "config_sha256", "modalities", "replay")


# ---------------------------------------------------------------------------
# The subject and its motion
# ---------------------------------------------------------------------------
def subject_skeleton(gt_pos: np.ndarray) -> tuple[Skeleton, float]:
    """The default skeleton (:func:`totalcap.sim.core.topology.default_skeleton`) with the bone
    lengths of ``gt_pos (T, 21, 3)`` metres (median joint-to-parent distance of each Vicon bone,
    along the default rest direction; end sites scaled with the subject) and its height, m."""
    P = dict(TC_PARENTS)
    base = default_skeleton(1.75)
    L = {}
    for k, n in enumerate(TC_JOINTS):
        if P[n] is not None:
            d = np.linalg.norm(gt_pos[:, k] - gt_pos[:, TC_JOINTS.index(P[n])], axis=-1)
            d = d[np.isfinite(d)]
            if len(d):
                L[n] = float(np.median(d))
    ratios = [L[n] / base.bone_lengths()[base.index(n)] for n in L if base.bone_lengths()[base.index(n)] > 0.03]
    if not ratios:
        raise UserError("replay: the ground-truth positions give no bone length")
    height = float(np.clip(1.75 * np.median(ratios), 0.6, 2.5))
    skel = default_skeleton(height)
    off = skel.offsets.copy()
    for n, length in L.items():
        j = skel.index(n)
        norm = np.linalg.norm(off[j])
        if norm > 1e-9 and length > 1e-3:
            off[j] = off[j] / norm * length
    return skel.with_offsets(off), height


def _fill(x: np.ndarray, quat: bool) -> np.ndarray:
    """``x (T, J, k)`` with non-finite frames of each joint filled from the nearest finite ones."""
    from totalcap.sim.core.interpolation import lerp_fill, slerp_fill

    x = np.array(x, float)
    for j in range(x.shape[1]):
        bad = ~np.isfinite(x[:, j]).all(-1)
        if bad.all():
            raise UserError(f"replay: joint {TC_JOINTS[j]} has no finite ground-truth sample")
        if bad.any():
            x[:, j] = (slerp_fill if quat else lerp_fill)(np.nan_to_num(x[:, j]), bad)
    return x


def replay_motion(gt_pos: np.ndarray, gt_ori: np.ndarray, fps: float, name: str = "replay") -> Motion:
    """The motion that replays ``gt_pos (T, 21, 3)`` m and ``gt_ori (T, 21, 4)`` w x y z (internal
    frame, rest = identity) on :func:`subject_skeleton` (meta: ``height_m``, ``fk_error_mm``, the
    mean distance of the replayed joints from the ground-truth ones)."""
    gt_pos, gt_ori = _fill(gt_pos, False), cv.quat_normalize(_fill(gt_ori, True))
    skel, height = subject_skeleton(gt_pos)
    T = len(gt_pos)
    G = np.tile([1.0, 0.0, 0.0, 0.0], (T, skel.num_joints, 1))
    for k, n in enumerate(TC_JOINTS):
        G[:, skel.index(n)] = gt_ori[:, k]
    for j, n in enumerate(skel.names):
        if n not in TC_JOINTS:
            G[:, j] = G[:, skel.parents[j]]
    m = Motion(skel, gt_pos[:, 0], local_from_global(skel, G), float(fps), name)
    pos, _ = m.fk()
    err = np.linalg.norm(pos[:, [skel.index(n) for n in TC_JOINTS]] - gt_pos, axis=-1)
    return replace(m, meta={"height_m": height, "fk_error_mm": float(1000.0 * err.mean())})


def _yaw(R: np.ndarray) -> float:
    return float(math.atan2(R[1, 0], R[0, 0]))


def imu_setup(shape, skel: Skeleton, calib_ref, calib_bone, imu_noise="none"):
    """``(imu_mounts, error_model, info)`` of the simulated IMUs: mounts at the default places
    turned as ``calib_bone (13, 4)`` (internal frame: the sensor in its bone) says, the error model
    ``imu_noise`` (preset name or :class:`~totalcap.sim.studio.imu.ImuErrorModel`) with the Xsens
    global heading of ``calib_ref (13, 4)`` (its mean; 0 without one)."""
    from totalcap.sim.studio.humanoid import ImuMount, default_imu_mounts
    from totalcap.sim.studio.imu import IMU_PRESETS

    mounts = default_imu_mounts(shape, skel)
    if calib_bone is not None:
        mounts = {s: ImuMount(m.pos, calib_bone[TC_SENSORS.index(s)]) if s in TC_SENSORS else m
                  for s, m in mounts.items()}
    heading = 0.0
    if calib_ref is not None:
        # R_ref maps the Xsens global frame into the world: world -> global is its transpose
        h = [_yaw(cv.quat_to_mat(q).T) for q in calib_ref]
        heading = float(np.angle(np.mean(np.exp(1j * np.array(h)))))
    em = IMU_PRESETS[imu_noise] if isinstance(imu_noise, str) else imu_noise
    em = replace(em, global_heading_deg=math.degrees(heading))
    info = {"mounts": "the recording's calib_imu_bone" if calib_bone is not None else "default (no calib_imu_bone)",
            "heading": "the recording's calib_imu_ref" if calib_ref is not None else "0 (no calib_imu_ref)",
            "global_heading_deg": math.degrees(heading)}
    return mounts, em, info


@dataclass
class Replay:
    """A sequence set up for replay: ``motion``, ``shape``, the humanoid ``hum`` with the cameras
    ``rig`` (a list of :class:`~totalcap.sim.core.camera.Camera`, or None), ``imu_mounts``, the
    IMU error model ``em``, ``info`` (JSON-ready) and, with the mesh body, ``body`` and ``garment``."""

    motion: Motion
    shape: object
    hum: object
    rig: list | None
    imu_mounts: dict
    em: object
    info: dict
    body: object = None          # the fitted BodyMesh of the mesh body (None: the capsule mannequin)
    garment: object = None       # its GarmentSpec (None: none)


def replay_garment(seed: int, subject: str, sex: str = "male"):
    """The garment of a replayed subject (``'S3'``), seeded as ``generate`` seeds subject S3's
    (:func:`totalcap.sim.studio.subject_body.seeded_garment`)."""
    from totalcap.sim.studio.subject_body import seeded_garment

    n = int(subject[1:]) if subject[1:].isdigit() else sum(map(ord, subject))
    return seeded_garment(seed, n, sex)


def _skin_mounts(body, shape, skel: Skeleton, mounts: dict, calib_bone) -> dict:
    """The IMU sites on ``body``'s skin (:func:`totalcap.sim.studio.body_physics.skin_imu_mounts`); with
    the recording's ``calib_bone`` each keeps the orientation it says (``mounts``)."""
    from totalcap.sim.studio.body_physics import skin_imu_mounts
    from totalcap.sim.studio.humanoid import ImuMount

    skin = skin_imu_mounts(body, shape, skel)
    if calib_bone is None:
        return {s: skin.get(s, m) for s, m in mounts.items()}
    return {s: ImuMount(skin[s].pos, m.quat) if s in skin else m for s, m in mounts.items()}


def prepare(files, rig=None, imu_noise="none", body: str = "capsules", garments: bool = False,
            seed: int = 0) -> Replay:
    """Set up the replay of a :class:`totalcap.sim.formats.totalcapture.SequenceFiles` (whole
    streams) on the cameras ``rig`` (None: no cameras), the visible ``body`` ``'capsules'`` or
    ``'mesh'`` (fitted to the sequence's bone lengths and mass; with ``garments``, dressed by
    :func:`replay_garment` of ``seed``)."""
    from totalcap.sim.studio.humanoid import BodyShape, compile_humanoid
    from totalcap.sim.studio.subject_body import check_body

    check_body(body)
    if files.gt_pos is None or files.gt_ori is None:
        raise UserError(f"{files.ref.subject}/{files.ref.seq}: replay needs both gt_skel_gbl_pos.txt and "
                        "gt_skel_gbl_ori.txt")
    T = min(len(files.gt_pos), len(files.gt_ori))
    motion = replay_motion(files.gt_pos[:T], files.gt_ori[:T], files.fps, f"{files.ref.subject}_{files.ref.seq}")
    h = motion.meta["height_m"]
    shape = BodyShape(f"{files.ref.subject}_replay", height=h, mass=float(np.clip(22.0 * h * h, 15.0, 250.0)))
    mounts, em, info = imu_setup(shape, motion.skeleton, files.calib_ref, files.calib_bone, imu_noise)
    mesh = garment = None
    if body == "mesh":
        from totalcap.sim.studio.body_mesh import fit_phenotype
        from totalcap.sim.studio.subject_body import mesh_body_record

        mesh = fit_phenotype(motion.skeleton, shape.mass, shape.sex)
        mounts = _skin_mounts(mesh, shape, motion.skeleton, mounts, files.calib_bone)
        garment = replay_garment(seed, files.ref.subject, shape.sex) if garments else None
        info = {**info, "mounts": info["mounts"] + ", on the mesh's skin",
                "body": {**mesh_body_record(mesh, shape.mass, None, garment), "sex": "assumed male"}}
    hum = compile_humanoid(shape, cameras=rig, imu_mounts=mounts, skeleton=motion.skeleton)
    info = {**info, "frames": T, "height_m": h, "fk_error_mm": motion.meta["fk_error_mm"]}
    return Replay(motion, shape, hum, rig, mounts, em, info, mesh, garment)


def play(rp: Replay, physics: bool, start, step, finish) -> dict:
    """Play the replay into sinks: ``state = start()``, ``step(state, i, data)`` per frame,
    ``finish(state, ok)`` at the end (``ok`` False: discard). With ``physics`` a motion the physics
    cannot track is played again kinematically (the returned playback record says so)."""
    import mujoco

    from totalcap.sim.studio.playback import iter_playback

    if physics:
        from totalcap.sim.studio.humanoid import compile_humanoid
        from totalcap.sim.studio.physics import PhysicsConfig, PhysicsPlayback, PhysicsTrackingError

        state = start()
        try:
            inertials = None
            if rp.body is not None:                       # the masses and inertias of the mesh's segments
                from totalcap.sim.studio.body_physics import segment_inertials

                inertials = segment_inertials(rp.body, rp.shape.mass)
            pb = PhysicsPlayback(compile_humanoid(rp.shape, cameras=rp.rig, imu_mounts=rp.imu_mounts,
                                                  skeleton=rp.motion.skeleton, inertials=inertials),
                                 rp.motion, PhysicsConfig())
            for i, d in pb:
                step(state, i, d)
            finish(state, True)
            return {"mode": "physics"}
        except PhysicsTrackingError as e:
            finish(state, False)
            fallback = f"physics playback failed, fell back to kinematic: {e}"
        except BaseException:
            finish(state, False)
            raise
    state = start()
    try:
        for i, d in iter_playback(rp.hum, rp.motion, mujoco.MjData(rp.hum.model)):
            step(state, i, d)
    except BaseException:
        finish(state, False)
        raise
    finish(state, True)
    return {"mode": "kinematic"} if not physics else {"mode": "kinematic", "warning": fallback}


def simulate_imu(rp: Replay, seed: int = 0, physics: bool = False):
    """The simulated IMU stream of a prepared replay: ``(ImuData (T, 13, ·), record)`` (the
    record: playback mode, lost samples, time offset)."""
    from totalcap.sim.formats.totalcapture import ImuData
    from totalcap.sim.studio.imu import ImuSimulator

    def start():
        return {"imu": ImuSimulator(rp.hum, rp.em, np.random.default_rng(seed), fps=rp.motion.fps), "f": []}

    def step(st, i, d):
        f = st["imu"].step(d)
        st["f"].append((f.quat.copy(), f.acc.copy(), f.gyro.copy(), f.mag.copy(), f.valid.copy()))

    out = {}
    rec = play(rp, physics, start, step, lambda st, ok: out.update(st) if ok else None)
    q, a, g, m, v = (np.array(x) for x in zip(*out["f"]))
    imu = out["imu"]
    data = ImuData(tuple(imu.sensors), q, a, g, m, v)
    return data, {"playback": rec, "imu_lost": [[int(t), s] for t, s in imu.lost_frames],
                  "time_offset_s": imu.time_offset}


# ---------------------------------------------------------------------------
# A whole dataset
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ReplayConfig:
    """What :func:`replay_dataset` does.

    Attributes:
        data: the recording's root (any layout :func:`totalcap.sim.formats.totalcapture.discover` knows).
        out: the dataset written.
        resolution: ``(width, height)`` of the simulated mattes (the rig is scaled to it).
        physics: physics playback (floor contact) instead of kinematic.
        imu_noise: error model of the simulated IMUs (a preset name or an ImuErrorModel).
        matte_noise: error model of the mattes (a preset name of :data:`totalcap.sim.studio.render.MATTE_PRESETS`).
        seed: seed of the simulated noise and of the garments.
        subjects, sequences: only these (lower-case names), None = all.
        body: the visible body, ``'mesh'`` (the fitted skinned mesh, its IMU sites on the skin and,
            in physics playback, its segment masses) or ``'capsules'`` (the mannequin).
        garments: with the mesh body, clothes and hair (:func:`replay_garment`).
    """

    data: str
    out: str
    resolution: tuple = (480, 270)
    physics: bool = False
    imu_noise: object = "xsens"
    matte_noise: str = "default"
    seed: int = 0
    subjects: tuple | None = None
    sequences: tuple | None = None
    body: str = "mesh"
    garments: bool = True


def _matte_sinks(rp: Replay, folder: Path, cfg: ReplayConfig, rng):
    """``(start, step, finish)`` of :func:`play` writing the mattes and the simulated IMU stream into ``folder``."""
    from totalcap.sim.formats.mattes import MatteWriter
    from totalcap.sim.formats.totalcapture import SensorsWriter
    from totalcap.sim.studio.imu import ImuSimulator
    from totalcap.sim.studio.playback import foot_points
    from totalcap.sim.studio.render import MATTE_PRESETS, MatteNoiser, SilhouetteRenderer

    subj, seq, T = rp.motion.name.split("_")[0], rp.motion.name.split("_", 1)[1], rp.motion.num_frames
    r_imu, r_matte = rng.spawn(2)

    def renderer():
        if rp.body is None:
            return SilhouetteRenderer(rp.hum.model, rp.rig, rp.hum.body_geom_ids)
        from totalcap.sim.studio.garments import GarmentLayer
        from totalcap.sim.studio.subject_body import MeshSilhouettes

        layer = None if rp.garment is None else GarmentLayer(rp.body, rp.garment, rp.motion.fps)
        return MeshSilhouettes(rp.hum, rp.rig, rp.body, layer)

    def start():
        return {"imu": ImuSimulator(rp.hum, rp.em, np.random.default_rng(r_imu), fps=rp.motion.fps),
                "ren": renderer(),
                "noise": MatteNoiser(MATTE_PRESETS[cfg.matte_noise], np.random.default_rng(r_matte), rp.rig),
                "sens": SensorsWriter(folder / layout.simulated_sensors_name(seq), "aux", T, TC_SENSORS),
                "mattes": [MatteWriter(folder / layout.matte_name(subj, seq, k + 1), c.width, c.height,
                                       rp.motion.fps) for k, c in enumerate(rp.rig)]}

    def step(st, i, d):
        f = st["imu"].step(d)
        st["sens"].write(f.quat, f.acc, f.gyro, f.mag)
        m = st["noise"].apply(st["ren"].render(d), foot_points(rp.hum, d))
        for c, w in enumerate(st["mattes"]):
            w.write(m[c])

    def finish(st, ok):
        st["ren"].close()
        for w in [st["sens"], *st["mattes"]]:
            w.close() if ok else w.abort()
        st["ok"] = ok

    return start, step, finish


def replay_sequence(files, folder: Path, cfg: ReplayConfig, rig) -> dict:
    """Replay one :class:`~totalcap.sim.formats.totalcapture.SequenceFiles` into ``folder``: the
    recording's files copied, the mattes and the simulated IMU stream written; returns its record."""
    folder.mkdir(parents=True, exist_ok=True)
    for kind, src in sorted(files.ref.files.items()):
        shutil.copyfile(src, folder / src.name)
    rp = prepare(files, rig, cfg.imu_noise, body=cfg.body, garments=cfg.garments, seed=cfg.seed)
    rng = np.random.default_rng(np.random.SeedSequence([int(cfg.seed), int(files.ref.subject[1:]),
                                                        sum(map(ord, files.ref.seq))]))
    holder = {}
    start, step, finish = _matte_sinks(rp, folder, cfg, rng)

    def start_kept():
        holder["st"] = start()
        return holder["st"]

    rec = play(rp, cfg.physics, start_kept, step, finish)
    imu = holder["st"]["imu"]
    return {**rp.info, "playback": rec, "copied": sorted(p.name for p in files.ref.files.values()),
            "simulated_imu": layout.simulated_sensors_name(files.ref.seq),
            "simulated_imu_lost": [[int(t), s] for t, s in imu.lost_frames],
            "simulated_imu_time_offset_s": imu.time_offset,
            "error_model": _jsonable_em(rp.em)}


def _jsonable_em(em) -> dict:
    from totalcap.sim.studio.imu import imu_preset_json

    return imu_preset_json(em)["error_model"]


def _source_manifest_keys(manifest: dict | None) -> dict:
    """The source manifest's keys the readers use (quaternion order, conventions, fps, ...)."""
    return {k: v for k, v in (manifest or {}).items() if k not in _COPIED_MANIFEST_KEYS_DROPPED}


def _lost(manifest: dict | None, key: str) -> list:
    shard = ((manifest or {}).get("shards") or {}).get(key)
    return list(shard.get("imu_lost", [])) if isinstance(shard, dict) else []


def replay_dataset(cfg: ReplayConfig, log=print) -> dict:
    """Replay every sequence of ``cfg.data`` into ``cfg.out`` (see the module docstring); returns
    the manifest written. A sequence without both ground-truth files is skipped and logged."""
    from totalcap.sim.formats.calibration import write_calibration
    from totalcap.sim.formats.totalcapture import discover, read_sequence_files
    from totalcap.sim.studio.rig import load_rig

    src, out = Path(cfg.data), Path(cfg.out)
    refs = [r for r in discover(src)
            if (cfg.subjects is None or r.subject.lower() in cfg.subjects)
            and (cfg.sequences is None or r.seq in cfg.sequences)]
    if not refs:
        raise UserError(f"--data {src}: no sequence to replay")
    w, h = cfg.resolution
    cal = refs[0].calibration
    rig = load_rig(cal, int(w), int(h))
    out.mkdir(parents=True, exist_ok=True)
    write_calibration(out / layout.CALIBRATION, rig)
    manifest, shards, skipped, conventions = None, {}, [], set()
    for ref in refs:
        key = f"{ref.subject}/{ref.seq}"
        if "gt_pos" not in ref.files or "gt_ori" not in ref.files:
            skipped.append({"shard": key, "error": "no gt_skel_gbl_pos.txt / gt_skel_gbl_ori.txt"})
            log(f"{key}: skipped (replay needs both ground-truth files)")
            continue
        files = read_sequence_files(src, ref.subject, ref.seq)
        manifest = manifest or files.manifest
        conventions.add(getattr(files, "gt_ori_convention", None))
        rec = replay_sequence(files, out / ref.subject / ref.seq, cfg, rig)
        shards[key] = {"frames": rec["frames"], "imu_lost": _lost(files.manifest, key), "replay": rec}
        log(f"{key}: {rec['frames']} frames replayed ({rec['playback']['mode']}; the replayed joints "
            f"{rec['fk_error_mm']:.1f} mm from the ground truth on average)")
    if not shards:
        raise UserError(f"--data {src}: no sequence with both ground-truth files")
    from totalcap.sim.formats.totalcapture import MANIFEST_CONVENTION_KEY

    extra = {MANIFEST_CONVENTION_KEY: conventions.pop()} if len(conventions) == 1 and None not in conventions else {}
    man = {**_source_manifest_keys(manifest), **extra, "format": REPLAY_FORMAT, "generator": "totalcap replay",
           "fps": float((manifest or {}).get("fps", 60.0)),
           "modalities": {"ground_truth": "real", "imu": "real", "mattes": "simulated",
                          "imu_simulated": "simulated", "calibration": "real" if cal else "simulated"},
           "replay": {"source": str(src), "rig": str(cal) if cal else "the default rig",
                      "resolution": [int(w), int(h)], "physics": bool(cfg.physics), "seed": int(cfg.seed),
                      "matte_noise": cfg.matte_noise, "body": cfg.body,
                      "garments": bool(cfg.garments and cfg.body == "mesh"),
                      "imu_noise": cfg.imu_noise if isinstance(cfg.imu_noise, str) else "a preset file"},
           "shards": shards, "skipped": skipped}
    atomic_write_text(out / layout.MANIFEST, json.dumps(man, indent=1, sort_keys=True) + "\n")
    return man
