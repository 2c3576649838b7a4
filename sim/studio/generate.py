"""The dataset generator: subjects × sequences -> a TotalCapture-layout dataset on disk.

One **shard** is one subject × sequence. :func:`run_shard` is a pure function of
``(cfg, shard)``: its randomness comes from ``np.random.SeedSequence([seed, subject, crc32(seq)])``
and the subject's shape from ``SeedSequence([seed, subject])``, so a shard gives the same
bytes wherever it runs (one process, a pool, a cluster engine). Per frame it streams
``iter_playback -> ImuSimulator.step -> SilhouetteRenderer.render -> MatteNoiser.apply`` (with
the mesh body, the default, :class:`totalcap.sim.studio.subject_body.MeshSilhouettes` renders)
into the file writers (memory flat in the sequence length, apart from the motion itself).

Layout written under ``OUT`` (see :mod:`totalcap.sim.formats.totalcapture` for the formats)::

    calibration.cal                      the rig as the studio "measured" it (perturbed by the
                                         matte model's calibration error; the true rig is in
                                         the manifest); absent with a studio per shard (below)
    manifest.json                        config, versions, subjects, per-shard records, sha256
    S1/acting1/gt_skel_gbl_pos.txt       inches, Vicon Y up
    S1/acting1/gt_skel_gbl_ori.txt       Vicon frame, the real files' bone frames ('tc-solved'), x y z w
                                         (manifest keys ``gt_ori_convention``, ``gt_ori_quat_order``)
    S1/acting1/acting1_Xsens_AuxFields.sensors, s1_acting1_Xsens.sensors
    S1/acting1/s1_acting1_calib_imu_ref.txt, s1_acting1_calib_imu_bone.txt
    S1/acting1/acting1_ZXY_Yup.bvh       the played motion on the subject's skeleton (inches, Y up,
                                         ZXY): *not* the real archives' "BlenderZXY_YmZ" convention
    S1/acting1/TC_S1_acting1_cam{k}_matte.mkv   FFV1 grey, foreground probability × 255
    S1/acting1/shard.json                this shard's record (merged into manifest.json)
    S1/acting1/calibration.cal           with ``rig='random'`` or ``noise_scale``: this shard's own
                                         studio (its rig and noise levels are in its record's
                                         ``studio``), preferred by the readers over a root one

A shard is written under ``S1/.tmp-acting1-<pid>/`` and renamed when complete, so a rerun
skips finished shards (their ``shard.json`` carries the config hash) and an interrupted one
leaves nothing but a temporary folder, removed by the next run. The manifest has no
timestamps: the same command and seed give identical bytes.
"""
from __future__ import annotations

import hashlib
import json
import os
import platform
import queue
import re
import shutil
import sys
import threading
import zlib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.errors import FormatError, UserError, atomic_write_text
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS
from totalcap.sim.formats import layout

MANIFEST_FORMAT = "totalcap-sim/1"
SEQUENCE_KINDS = ("rom", "walking", "freestyle", "acting")
_KIND_WORDS = {
    "walking": ("walk", "gait", "stroll", "march", "stride"),
    "rom": ("rom", "range", "tpose", "calib"),
    "acting": ("act", "punch", "kick", "respond", "gesture", "talk", "fight", "box", "wave", "point", "greet",
               "argue", "phone", "drink", "throw"),
    "freestyle": ("free", "dance", "jump", "run", "sport", "yoga", "stretch", "hop", "skip"),
}


# ---------------------------------------------------------------------------
# Configuration and shards
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class GenerateConfig:
    """Everything that decides a generated dataset's bytes (saved in the manifest).

    Attributes:
        motions: BVH files, folders of BVH files (searched recursively) and/or ``'procedural'`` (the
            library) and ``'procedural-extra'`` (crouch1, kneel1, jump1, turn1, overhead1, floorsit1, ...).
        out: output folder.
        subjects: number of subjects S1..SN. The first ones take the named shapes of
            :data:`totalcap.sim.studio.humanoid.SUBJECT_SHAPES` (without 'default'), the rest
            :func:`totalcap.sim.studio.humanoid.random_shape` seeded from ``(seed, subject)``.
        rig: a ``calibration.cal`` for the cameras, None = :func:`totalcap.sim.studio.rig.default_rig`,
            ``'random'`` (:data:`RANDOM_RIG`) = a rig per shard, :func:`totalcap.sim.studio.rig.random_rig`
            drawn from the shard's seed (6-12 cameras round typical studios).
        resolution: ``(width, height)`` of the mattes (the rig is scaled to it).
        imu_noise: key of :data:`totalcap.sim.studio.imu.IMU_PRESETS` ('none', 'xsens', 'harsh'), or an
            :class:`totalcap.sim.studio.imu.ImuErrorModel` (e.g. a scaled preset, for noise studies).
        matte_noise: key of :data:`totalcap.sim.studio.render.MATTE_PRESETS` ('none', 'default', 'harsh'), or a
            :class:`totalcap.sim.studio.render.MatteNoise`.
        seed: the dataset seed.
        max_frames: cap on the frames of every sequence (None = whole motions).
        seconds: length of each procedural motion, s.
        fps: frame rate of everything written, Hz.
        quat_order: order written in ``gt_skel_gbl_ori.txt`` ('xyzw' or 'wxyz').
        xsens_sensors: also write the 7-value ``s{N}_{seq}_Xsens.sensors`` beside AuxFields.
        center: shift each motion horizontally so that the middle of its root path's bounding
            box is at the capture volume's centre (world x = y = 0), where the rig looks.
        first_subject: the subjects are ``S{first_subject}`` .. ``S{first_subject + subjects - 1}``
            (e.g. 4 with 2 subjects: S4 and S5, the official unseen subjects' names and shapes).
        sequences: keep only the sequences of these names (e.g. the test split's walking2,
            freestyle3, acting3); None keeps all.
        physics: play the motions through the physics simulation (:mod:`totalcap.sim.studio.physics`: floor
            contact, heel strikes) instead of kinematically; ground truth is then the simulated
            body. A shard whose motion cannot be tracked falls back to kinematic playback with a
            warning in its record (``playback``).
        ground_contact: plant the stance feet of mocap motions on the floor
            (:func:`totalcap.sim.studio.ground_contact.plant_motion`; each shard's record has what it did
            under ``motion.meta.ground_contact``); procedural motions are drawn with their feet on
            the floor and are left as they are. In the manifest's config only when off, so that the
            config digest of a dataset made before the option existed is unchanged.
        noise_scale: ``(lo, hi)``: per shard, the IMU and the matte error models (``imu_noise``,
            ``matte_noise``) are scaled by two factors drawn independently and uniformly in
            ``[lo, hi]`` from the shard's seed (:meth:`totalcap.sim.studio.imu.ImuErrorModel.scaled`,
            :meth:`totalcap.sim.studio.render.MatteNoise.scaled`, the written calibration's error
            included); None = the models as they are. In the manifest's config only when set.

        body: the visible body that makes the mattes: ``'mesh'``, the subject's skinned Anny mesh
            (:func:`totalcap.sim.studio.subject_body.subject_body`, rasterized by
            :class:`totalcap.sim.studio.subject_body.MeshSilhouettes`; the manifest's
            ``subjects.S{n}.body`` records it), or ``'capsules'``, the humanoid's capsule
            mannequin (MuJoCo's segmentation render). In the manifest's config only when not
            ``'capsules'``, so that the config digest of a dataset made before the option existed
            (capsules) is unchanged and it resumes with ``body='capsules'``.
        garments: dress each mesh subject in clothes and hair drawn from its seed
            (:func:`totalcap.sim.studio.subject_body.subject_garment`, recorded under
            ``subjects.S{n}.body.garment``); False draws the naked mesh. In the manifest's config
            only when False with the mesh body.

    With ``rig='random'`` or ``noise_scale`` every shard has its own studio (:func:`per_shard_studio`):
    its calibration is written into its sequence folder and there is no root ``calibration.cal``.
    """

    motions: tuple[str, ...] = ("procedural",)
    out: str = "dataset"
    subjects: int = 5
    rig: str | None = None
    resolution: tuple[int, int] = (480, 270)
    imu_noise: str = "xsens"
    matte_noise: str = "default"
    seed: int = 0
    max_frames: int | None = None
    seconds: float = 30.0
    fps: float = 60.0
    quat_order: str = "xyzw"
    xsens_sensors: bool = True
    center: bool = True
    physics: bool = False
    first_subject: int = 1
    sequences: tuple[str, ...] | None = None
    ground_contact: bool = True
    noise_scale: tuple[float, float] | None = None
    body: str = "mesh"
    garments: bool = True

    def to_json(self) -> dict:
        d = asdict(self)
        if d["body"] == "capsules":
            d.pop("body")
        if d["garments"] or d.get("body") is None:
            d.pop("garments")
        if d["ground_contact"]:
            d.pop("ground_contact")
        if d["noise_scale"] is None:
            d.pop("noise_scale")
        else:
            d["noise_scale"] = [float(x) for x in self.noise_scale]
        d["motions"] = list(self.motions)
        d["resolution"] = list(self.resolution)
        d["sequences"] = None if self.sequences is None else list(self.sequences)
        d.pop("out")
        return d

    def digest(self) -> str:
        """sha256 of the output-deciding fields (``out`` excluded)."""
        return hashlib.sha256(json.dumps(self.to_json(), sort_keys=True).encode()).hexdigest()


@dataclass(frozen=True)
class Shard:
    """One subject × sequence.

    Attributes:
        subject: ``'S1'``...; subject_index: 1-based.
        seq: sequence name, e.g. ``'walking4'``.
        source: ``'procedural:<library key>'`` or a BVH path.
        frames: expected number of frames (for the progress bar; the shard writes what the
            prepared motion has, capped by ``max_frames``).
    """

    subject: str
    subject_index: int
    seq: str
    source: str
    frames: int = 0

    @property
    def key(self) -> str:
        return f"{self.subject}/{self.seq}"


def imu_model(cfg: GenerateConfig):
    """The IMU error model: ``cfg.imu_noise`` is a preset name or an :class:`totalcap.sim.studio.imu.ImuErrorModel`."""
    from totalcap.sim.studio.imu import IMU_PRESETS

    if isinstance(cfg.imu_noise, str):
        if cfg.imu_noise not in IMU_PRESETS:
            raise UserError(f"--imu-noise: unknown preset {cfg.imu_noise!r}; known: {', '.join(IMU_PRESETS)}")
        return IMU_PRESETS[cfg.imu_noise]
    return cfg.imu_noise


def matte_model(cfg: GenerateConfig):
    """The matte error model: ``cfg.matte_noise`` is a preset name or a :class:`totalcap.sim.studio.render.MatteNoise`."""
    from totalcap.sim.studio.render import MATTE_PRESETS

    if isinstance(cfg.matte_noise, str):
        if cfg.matte_noise not in MATTE_PRESETS:
            raise UserError(f"--matte-noise: unknown preset {cfg.matte_noise!r}; known: {', '.join(MATTE_PRESETS)}")
        return MATTE_PRESETS[cfg.matte_noise]
    return cfg.matte_noise


RANDOM_RIG = "random"
"""``GenerateConfig.rig`` (``--rig random``) for a rig per shard."""
_RIG_STREAM, _NOISE_STREAM, _CALIB_STREAM = 0x7216, 0x9015, 0x0CA1


def per_shard_studio(cfg: GenerateConfig) -> bool:
    """Whether every shard of ``cfg`` has a studio of its own (a random rig, or sampled noise levels)."""
    return cfg.rig == RANDOM_RIG or cfg.noise_scale is not None


def _check_studio(cfg: GenerateConfig) -> None:
    """UserError for a ``noise_scale`` that is not ``(lo, hi)`` with ``0 <= lo <= hi``, finite."""
    ns = cfg.noise_scale
    if ns is not None and not (len(ns) == 2 and all(np.isfinite(float(x)) for x in ns) and 0 <= ns[0] <= ns[1]):
        raise UserError(f"--noise-scale {ns}: expected LO:HI with 0 <= LO <= HI (e.g. 0:4)")


def _studio_seed(cfg: GenerateConfig, shard: Shard, stream: int) -> np.random.SeedSequence:
    """The SeedSequence of one of a shard's studio draws (``stream``: its rig, its noise levels, its
    written calibration), apart from the shard's IMU and matte streams, which stay as they are."""
    return np.random.SeedSequence([int(cfg.seed), int(shard.subject_index), zlib.crc32(shard.seq.encode()), stream])


def shard_noise_scales(cfg: GenerateConfig, shard: Shard) -> tuple[float, float]:
    """``(imu, matte)``: the factors of a shard's error models, each uniform in ``cfg.noise_scale``
    (drawn from the shard's seed); ``(1, 1)`` without ``noise_scale``."""
    if cfg.noise_scale is None:
        return 1.0, 1.0
    lo, hi = (float(x) for x in cfg.noise_scale)
    f = np.random.default_rng(_studio_seed(cfg, shard, _NOISE_STREAM)).uniform(lo, hi, 2)
    return float(f[0]), float(f[1])


def _shard_matte_model(cfg: GenerateConfig, shard: Shard):
    """The matte error model of a shard: ``cfg``'s, scaled by the shard's matte factor."""
    m = matte_model(cfg)
    return m if cfg.noise_scale is None else m.scaled(shard_noise_scales(cfg, shard)[1])


def subject_indices(cfg: GenerateConfig) -> range:
    """The 1-based subject numbers of ``cfg``."""
    return range(cfg.first_subject, cfg.first_subject + cfg.subjects)


def shard_seed(cfg: GenerateConfig, subject_index: int, seq: str | None = None) -> np.random.SeedSequence:
    """The SeedSequence of a subject (``seq=None``) or of one shard."""
    entropy = [int(cfg.seed), int(subject_index)]
    if seq is not None:
        entropy.append(zlib.crc32(seq.encode()))
    return np.random.SeedSequence(entropy)


def subject_shape(cfg: GenerateConfig, subject_index: int):
    """The :class:`totalcap.sim.studio.humanoid.BodyShape` of subject ``S{subject_index}``
    (:func:`totalcap.sim.studio.subject_body.subject_shape`)."""
    from totalcap.sim.studio.subject_body import subject_shape as shape

    return shape(cfg, subject_index)


def _library_seed(cfg: GenerateConfig, subject_index: int) -> int:
    return int(shard_seed(cfg, subject_index).generate_state(1)[0])


def _procedural_names(group: str = "procedural") -> list[str]:
    """Names of the procedural library's sequences ('rom1'.., 'walking1'.., ...); of the extra
    motions ('crouch1', 'kneel1', ..., :data:`totalcap.sim.studio.motions.EXTRA_NAMES`) for
    ``group='procedural-extra'``."""
    from totalcap.sim.studio.motions import EXTRA_NAMES, GENERATORS

    if group == "procedural-extra":
        return list(EXTRA_NAMES)
    return [f"{kind}{k}" for kind in GENERATORS for k in (1, 2, 3)]


def guess_kind(name: str) -> str:
    """TotalCapture sequence type of a motion named ``name``: 'walking', 'rom', 'acting' or
    'freestyle' (the default) from words in the name."""
    tokens = [t for t in re.split(r"[^a-z]+", name.lower()) if t]
    for kind in ("walking", "rom", "acting", "freestyle"):
        if any(t.startswith(w) for t in tokens for w in _KIND_WORDS[kind]):
            return kind
    return "freestyle"


def _bvh_files(paths) -> list[Path]:
    out = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            out += sorted(q for q in p.rglob("*") if q.suffix.lower() in (".bvh", ".amc") and q.is_file())
        elif p.is_file():
            out.append(p)
        else:
            raise UserError(f"--motions: {p} is neither 'procedural', a BVH or AMC file nor a folder")
    seen, uniq = set(), []
    for p in out:
        r = p.resolve()
        if r not in seen:
            seen.add(r)
            uniq.append(p)
    return uniq


def check_body(body: str) -> str:
    """``body`` if it is 'mesh' or 'capsules', else UserError (:func:`totalcap.sim.studio.subject_body.check_body`)."""
    from totalcap.sim.studio.subject_body import check_body as check

    return check(body)


def plan_shards(cfg: GenerateConfig) -> tuple[list[Shard], list[dict]]:
    """All shards of ``cfg`` (subjects in order, then sequences) and the motions skipped
    (``[{'source', 'error'}]``: BVH or AMC files that do not parse, with file and line, or whose
    joint names no built-in scheme fits, with the reason)."""
    from totalcap.sim.formats.asf_amc import parse_motion_file
    from totalcap.sim.studio.joint_maps import match_scheme

    if cfg.subjects < 1 or cfg.first_subject < 1:
        raise UserError("--subjects and --first-subject must be at least 1")
    _check_studio(cfg)
    check_body(cfg.body)
    seqs: list[tuple[str, str, int]] = []   # (seq, source, frames)
    counts = {k: 0 for k in SEQUENCE_KINDS}
    skipped = []
    bvh_inputs = [m for m in cfg.motions if m not in ("procedural", "procedural-extra")]
    if "procedural" in cfg.motions:
        for name in _procedural_names():
            mk = re.match(r"([a-z]+)(\d+)$", name)
            if mk and mk[1] in counts:
                counts[mk[1]] = max(counts[mk[1]], int(mk[2]))
            seqs.append((name, f"procedural:{name}", int(round(cfg.seconds * cfg.fps))))
    if "procedural-extra" in cfg.motions:
        n_frames = int(round(cfg.seconds * cfg.fps))
        seqs += [(n, f"procedural:{n}", n_frames) for n in _procedural_names("procedural-extra")]
    for p in _bvh_files(bvh_inputs):
        try:
            b, _ = parse_motion_file(p)
        except (FormatError, UserError, UnicodeDecodeError, OSError) as e:   # no ASF beside an AMC: UserError
            skipped.append({"source": str(p), "error": str(e)})
            continue
        match = match_scheme(b.skeleton())
        if not match.usable:
            skipped.append({"source": str(p), "error": f"{p}: cannot be retargeted: {match.reason}"})
            continue
        kind = guess_kind(p.stem)
        counts[kind] += 1
        n = int(round(b.num_frames * b.frame_time * cfg.fps)) if b.frame_time > 0 else b.num_frames
        seqs.append((f"{kind}{counts[kind]}", str(p), max(n, 1)))
    if not seqs:
        raise UserError("no usable motion: give BVH files, folders or 'procedural'"
                        + (f" (skipped: {'; '.join(s['error'] for s in skipped)})" if skipped else ""))
    cap = cfg.max_frames
    shards = [Shard(f"S{i}", i, seq, src, min(n, cap) if cap else n)
              for i in subject_indices(cfg) for seq, src, n in seqs
              if cfg.sequences is None or seq in {q.lower() for q in cfg.sequences}]
    if not shards:
        raise UserError(f"--sequences {', '.join(cfg.sequences or ())}: none of the motions is named so "
                        f"(they are {', '.join(s for s, _, _ in seqs)})")
    return shards, skipped


# ---------------------------------------------------------------------------
# One shard
# ---------------------------------------------------------------------------
def _sha256(path: Path) -> str:
    from totalcap.sim.core.errors import file_sha256

    return file_sha256(path)


def _rig(cfg: GenerateConfig, shard: Shard | None = None):
    """The true cameras: ``cfg.rig``'s, or with ``'random'`` the ``shard``'s own draw."""
    from totalcap.sim.studio.rig import load_rig, random_rig

    w, h = cfg.resolution
    if cfg.rig == RANDOM_RIG:
        if shard is None:
            raise ValueError("rig 'random' is drawn per shard: give the shard")
        return random_rig(np.random.default_rng(_studio_seed(cfg, shard, _RIG_STREAM)), width=int(w), height=int(h))
    return load_rig(cfg.rig, int(w), int(h))


def _written_rig(cfg: GenerateConfig, rig, shard: Shard | None = None):
    """The calibration written to ``calibration.cal``: one studio calibration per dataset, or with
    ``shard`` that shard's own (its matte model's calibration error, its own seed)."""
    from totalcap.sim.studio.render import MATTE_PRESETS, MatteNoiser

    if shard is not None:
        rng = np.random.default_rng(_studio_seed(cfg, shard, _CALIB_STREAM))
        return MatteNoiser(_shard_matte_model(cfg, shard), rng, rig).perturbed_cameras()
    rng = np.random.default_rng(np.random.SeedSequence([int(cfg.seed), 0x0CA1]))
    return MatteNoiser(matte_model(cfg), rng, rig).perturbed_cameras()


def _studio_record(cfg: GenerateConfig, shard: Shard, rig) -> dict:
    """A shard's own studio, for its record: the rig (``'random'``, a file or ``'default'``), its
    true cameras as ``calibration.cal`` text, and the noise factors drawn."""
    from totalcap.sim.formats.calibration import format_calibration

    f_imu, f_matte = shard_noise_scales(cfg, shard)
    return {"rig": cfg.rig or "default", "cameras": len(rig), "calibration_file": f"{shard.key}/{layout.CALIBRATION}",
            "true_calibration_cal": format_calibration(rig),
            "imu_noise_scale": float(round(f_imu, 12)), "matte_noise_scale": float(round(f_matte, 12))}


def _load_motion(cfg: GenerateConfig, shard: Shard, skel):
    """The shard's motion on ``skel`` at ``cfg.fps`` (:func:`totalcap.sim.studio.sources.load_motion`; a
    procedural one drawn on the subject's skeleton, depending only on (seed, subject, name)), cut
    to ``max_frames`` and centred as ``cfg`` asks; and the retarget report (None if not retargeted)."""
    from totalcap.sim.studio.sources import load_motion

    if shard.source.startswith("procedural:"):
        m, rep = load_motion(shard.source, skel, seed=_library_seed(cfg, shard.subject_index),
                             seconds=float(cfg.seconds), fps=cfg.fps,
                             draw_on=subject_shape(cfg, shard.subject_index).skeleton())
    else:
        from totalcap.sim.studio.humanoid import compile_humanoid

        hum = compile_humanoid(subject_shape(cfg, shard.subject_index)) if cfg.ground_contact else None
        m, rep = load_motion(shard.source, skel, fps=cfg.fps, ground_contact=hum)
    if cfg.max_frames:
        m = m.slice(0, int(cfg.max_frames))
    if cfg.center:
        xy = m.root_pos[:, :2]
        mid = 0.5 * (xy.min(0) + xy.max(0))
        m = replace(m, root_pos=m.root_pos - np.array([mid[0], mid[1], 0.0]),
                    meta={**m.meta, "center_shift_m": [float(-mid[0]), float(-mid[1]), 0.0]})
    return m, rep


def shard_paths(subject: str, seq: str) -> dict[str, str]:
    """File names of one shard (relative to its folder)."""
    return layout.shard_files(subject, seq)


def matte_name(subject: str, seq: str, cam: int) -> str:
    return layout.matte_name(subject, seq, cam)


def run_shard(cfg: GenerateConfig, shard: Shard, progress=None) -> dict:
    """Generate one subject × sequence under ``cfg.out`` and return its record (also written
    as ``shard.json`` in the sequence folder). ``progress(n)`` is called with frame counts.

    Pure in ``(cfg, shard)``: the same inputs give the same bytes anywhere. With
    ``cfg.physics`` a motion the physics cannot track (:class:`totalcap.sim.studio.physics.PhysicsTrackingError`)
    is generated again kinematically, the record's ``playback`` saying so (never silently).
    """
    if cfg.physics:
        from totalcap.sim.studio.physics import PhysicsTrackingError

        try:
            return _run_shard(cfg, shard, progress, physics=True)
        except PhysicsTrackingError as e:
            import warnings

            warnings.warn(f"{shard.key}: physics playback failed, falling back to kinematic: {e}", stacklevel=2)
            return _run_shard(cfg, shard, progress, physics=False, fallback=str(e))
    return _run_shard(cfg, shard, progress)


def _run_shard(cfg: GenerateConfig, shard: Shard, progress=None, physics: bool = False,
               fallback: str | None = None) -> dict:
    """:func:`run_shard` in one playback mode (``physics``, or kinematic; ``fallback``: why physics
    failed). Over 60 lines: the temporary folder, the writers and the renderer live and are cleaned
    up on failure as one unit; the frame loop and the record are their own functions."""
    import mujoco

    from totalcap.sim.formats.bvh import write_bvh
    from totalcap.sim.formats.mattes import MatteWriter
    from totalcap.sim.formats.totalcapture import (GroundTruthWriter, SensorsWriter, bone_calibration_from_internal,
                                                   imu_calibration_to_internal, write_imu_calibration)
    from totalcap.sim.studio.humanoid import compile_humanoid
    from totalcap.sim.studio.imu import ImuSimulator
    from totalcap.sim.studio.playback import iter_playback
    from totalcap.sim.studio.render import MatteNoiser, SilhouetteRenderer
    from totalcap.sim.studio.subject_body import subject_humanoid_overrides

    out = Path(cfg.out)
    final = out / shard.subject / shard.seq
    tmp = out / shard.subject / f".tmp-{shard.seq}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    shape = subject_shape(cfg, shard.subject_index)
    skel = shape.skeleton()
    rng_imu, rng_matte = (np.random.default_rng(s) for s in shard_seed(cfg, shard.subject_index, shard.seq).spawn(2))
    renderer = None
    try:
        motion, rep = _load_motion(cfg, shard, skel)
        rig = _rig(cfg, shard)
        over = subject_humanoid_overrides(cfg, shard.subject_index, inertials=physics)
        hum = compile_humanoid(shape, cameras=rig, **over)
        if physics:   # its own model (PhysicsPlayback changes the timestep); the renderer draws its data
            from totalcap.sim.studio.physics import PhysicsConfig, PhysicsPlayback

            phys = PhysicsPlayback(compile_humanoid(shape, cameras=rig, **over), motion, PhysicsConfig())
        imu = ImuSimulator(hum, _shard_imu_model(cfg, shard), rng_imu, fps=cfg.fps)
        renderer = (SilhouetteRenderer(hum.model, rig, hum.body_geom_ids) if cfg.body == "capsules" else
                    _mesh_renderer(cfg, shard, hum, rig))
        noiser = MatteNoiser(_shard_matte_model(cfg, shard), rng_matte, rig)
        names = shard_paths(shard.subject, shard.seq)
        body = np.array([hum.body_ids[j] for j in TC_JOINTS])
        T = motion.num_frames
        sensors = tuple(imu.sensors)
        writers = [GroundTruthWriter(tmp, cfg.quat_order),
                   SensorsWriter(tmp / names["sensors_aux"], "aux", T, sensors)]
        if cfg.xsens_sensors:
            writers.append(SensorsWriter(tmp / names["sensors_xsens"], "xsens", T, sensors))
        mattes = [MatteWriter(tmp / matte_name(shard.subject, shard.seq, k + 1), c.width, c.height, cfg.fps)
                  for k, c in enumerate(rig)]
        writers += mattes
        stage = _MatteStage(noiser, mattes)
        frames = phys if physics else iter_playback(hum, motion, mujoco.MjData(hum.model))
        _write_frames(frames, hum, imu, renderer, stage, writers, body, cfg.xsens_sensors, progress)
        for w in writers:
            w.close()
        renderer.close()
        renderer = None
        q_ref, q_ib = imu.calibration()
        write_imu_calibration(tmp / names["calib_ref"], q_ref, sensors)
        # the bone frames of the orientation file (tc-solved): R_bone_file = R_ref R_imu R_ibᵀ holds
        q_ib = bone_calibration_from_internal(imu_calibration_to_internal(q_ib), sensors)
        write_imu_calibration(tmp / names["calib_bone"], q_ib, sensors)
        write_bvh(tmp / names["bvh"], phys.simulated_motion() if physics else motion, up="y", unit_m=cv.INCH,
                  rotation_order="ZXY")   # physics: the simulated body, as the ground truth
        if per_shard_studio(cfg):
            from totalcap.sim.formats.calibration import write_calibration

            write_calibration(tmp / layout.CALIBRATION, _written_rig(cfg, rig, shard))
        files = {p.name: _sha256(p) for p in sorted(tmp.iterdir()) if p.is_file()}
        record = _shard_record(cfg, shard, motion, rep, imu, phys if physics else None, fallback, files)
        if per_shard_studio(cfg):
            record["studio"] = _studio_record(cfg, shard, rig)
        atomic_write_text(tmp / layout.SHARD_RECORD, json.dumps(record, indent=1, sort_keys=True) + "\n")
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        return record
    except BaseException:
        if renderer is not None:
            renderer.close()
        shutil.rmtree(tmp, ignore_errors=True)
        raise


class _MatteStage:
    """Matte noise + FFV1 encoding in one background thread, overlapping the next frame's
    render (OpenCV and NumPy release the GIL). Frames are processed in order by a single
    thread, so the noiser's random draws, and the bytes, are those of a serial loop. The
    queue holds at most two frames (memory flat)."""

    def __init__(self, noiser, writers):
        self.noiser, self.writers = noiser, writers
        self.q: queue.Queue = queue.Queue(maxsize=2)
        self.error: BaseException | None = None
        self.th = threading.Thread(target=self._run, daemon=True)
        self.th.start()

    def _run(self):
        while True:
            item = self.q.get()
            if item is None:
                return
            if self.error is not None:
                continue
            try:
                m = self.noiser.apply(*item)
                for c, w in enumerate(self.writers):
                    w.write(m[c])
            except BaseException as e:  # noqa: BLE001 - re-raised in the main thread
                self.error = e

    def put(self, masks, feet):
        if self.error is not None:
            raise self.error
        self.q.put((masks, feet))

    def finish(self, abort: bool = False):
        if abort:
            self.error = self.error or RuntimeError("aborted")
        self.q.put(None)
        self.th.join()
        if self.error is not None and not abort:
            raise self.error


def _mesh_renderer(cfg: GenerateConfig, shard: Shard, hum, rig):
    """The clean masks of the subject's mesh body (:class:`totalcap.sim.studio.subject_body.MeshSilhouettes`,
    the renderer's interface), clothed by its garment layer (a fresh one per shard) unless
    ``cfg.garments`` is off."""
    from totalcap.sim.studio.garments import GarmentLayer
    from totalcap.sim.studio.subject_body import MeshSilhouettes, subject_body, subject_garment

    body = subject_body(cfg, shard.subject_index)
    spec = subject_garment(cfg, shard.subject_index)
    return MeshSilhouettes(hum, rig, body, None if spec is None else GarmentLayer(body, spec, cfg.fps))


def _shard_imu_model(cfg: GenerateConfig, shard: Shard):
    """The IMU error model of a shard: ``cfg``'s, except that a mocap clip, which does not start
    with the T-pose a real calibration would use, calibrates against the true bone rotations of
    its first second (``calib_pose='vicon'``; still from the noisy readings, so mounting and
    fusion errors stay in the written calibration)."""
    em = imu_model(cfg)
    if not shard.source.startswith("procedural:") and em.calib_pose == "tpose":
        em = replace(em, calib_pose="vicon")
    if cfg.noise_scale is not None:
        em = em.scaled(shard_noise_scales(cfg, shard)[0])
    return em


def _write_frames(frames, hum, imu, renderer, stage, writers, body: np.ndarray, xsens: bool, progress) -> None:
    """Play ``frames`` (``(i, data)`` of a playback) into a shard's writers: the joints' ground
    truth (``writers[0]``, bodies ``body``), the IMU readings (``writers[1]``, and ``writers[2]``
    with ``xsens``) and the rendered mattes (``stage``); ``progress(n)`` every 30 frames. On any
    failure the stage and the writers are aborted."""
    from totalcap.sim.studio.playback import foot_points

    try:
        pending = 0
        for i, d in frames:
            fr = imu.step(d)
            stage.put(renderer.render(d), foot_points(hum, d))
            writers[0].write(d.xpos[body], d.xquat[body])
            writers[1].write(fr.quat, fr.acc, fr.gyro, fr.mag)
            if xsens:
                writers[2].write(fr.quat, fr.acc)
            pending += 1
            if progress is not None and pending >= 30:
                progress(pending)
                pending = 0
        stage.finish()
        if progress is not None and pending:
            progress(pending)
    except BaseException:
        stage.finish(abort=True)
        for w in writers:
            w.abort()
        raise


def _shard_record(cfg: GenerateConfig, shard: Shard, motion, rep, imu, phys, fallback: str | None,
                  files: dict[str, str]) -> dict:
    """A shard's record (``shard.json``): source, config digest, frames, motion, retarget report,
    IMU info and lost samples, the playback (``phys``: the physics playback, None: kinematic, with
    ``fallback`` saying why physics failed) and the sha256 of its ``files``."""
    return {
        "subject": shard.subject,
        "seq": shard.seq,
        "source": shard.source,
        "source_sha256": None if shard.source.startswith("procedural:") else _sha256(Path(shard.source)),
        "config_sha256": cfg.digest(),
        "frames": motion.num_frames,
        "fps": cfg.fps,
        "motion": {"name": motion.name, "meta": _jsonable(motion.meta)},
        "retarget": None if rep is None else {"scheme": rep.scheme, "missing": list(rep.missing),
                                             "dropped": list(rep.dropped), "scale": float(rep.scale)},
        "imu": _jsonable(imu.info()),
        "imu_lost": [[int(t), s] for t, s in imu.lost_frames],
        "playback": ({"mode": "physics", "config": phys.cfg.to_dict(),
                      "summary": _jsonable(phys.log.summary(motion.fps, phys.cfg.fall_height_m)),
                      **phys.log.per_frame()} if phys is not None else
                     {"mode": "kinematic", "warning": None if fallback is None else
                      f"physics playback failed, fell back to kinematic: {fallback}"}),
        "files": {f"{shard.subject}/{shard.seq}/{k}": v for k, v in files.items()},
    }


def _jsonable(x):
    """JSON-ready copy: numpy arrays/scalars to lists/numbers, floats rounded to 12 digits."""
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        return float(round(float(x), 12))
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


# ---------------------------------------------------------------------------
# The whole dataset
# ---------------------------------------------------------------------------
def _versions() -> dict:
    import cv2
    import mujoco
    import scipy

    from totalcap.sim import __version__

    return {"totalcap": __version__, "python": platform.python_version(), "numpy": np.__version__,
            "scipy": scipy.__version__, "mujoco": mujoco.__version__, "opencv": cv2.__version__}


def _subject_record(cfg: GenerateConfig, i: int) -> dict:
    from totalcap.sim.studio.humanoid import default_imu_mounts
    from totalcap.sim.studio.subject_body import subject_humanoid_overrides

    shape = subject_shape(cfg, i)
    skel = shape.skeleton()
    mounts = default_imu_mounts(shape, skel)
    mounts.update(subject_humanoid_overrides(cfg, i, inertials=False).get("imu_mounts", {}))
    body = {} if cfg.body == "capsules" else {"body": _jsonable(_body_record(cfg, i))}
    return {
        **body,
        "shape": _jsonable(asdict(shape)),
        "bone_lengths_m": {n: float(round(v, 12)) for n, v in zip(skel.names, skel.bone_lengths())},
        "offsets_m": {n: _jsonable(o) for n, o in zip(skel.names, skel.offsets)},
        "imu_mounts": {s: {"bone": SENSOR_BONE.get(s), "pos_m": _jsonable(m.pos), "quat_wxyz": _jsonable(m.quat)}
                       for s, m in mounts.items()},
    }


def _calibration_record(cfg: GenerateConfig) -> dict:
    """The manifest's ``calibration``: the root file and the true rig, or with a studio per shard
    where each shard's is (and the fixed rig's true cameras when the rig is not random)."""
    from totalcap.sim.formats.calibration import format_calibration

    if not per_shard_studio(cfg):
        return {"file": layout.CALIBRATION, "true_calibration_cal": format_calibration(_rig(cfg)),
                "written_with_error": cfg.matte_noise != "none"}
    return {"file": None, "per_shard": f"S<n>/<seq>/{layout.CALIBRATION}; the true cameras and the noise factors "
                                       "are in each shard's record under 'studio'",
            "true_calibration_cal": None if cfg.rig == RANDOM_RIG else format_calibration(_rig(cfg)),
            "written_with_error": cfg.matte_noise != "none"}


def _body_record(cfg: GenerateConfig, i: int) -> dict:
    """``subjects.S{i}.body`` of a mesh-body dataset (:func:`totalcap.sim.studio.subject_body.body_record`)."""
    from totalcap.sim.studio.subject_body import body_record, subject_garment

    return body_record(cfg, i, subject_garment(cfg, i))


def write_manifest(cfg: GenerateConfig, shards: list[Shard], skipped: list[dict]) -> dict:
    """Merge the finished shards' ``shard.json`` into ``OUT/manifest.json`` (atomic)."""
    out = Path(cfg.out)
    records = {}
    for s in shards:
        p = out / s.subject / s.seq / layout.SHARD_RECORD
        if p.is_file():
            records[s.key] = json.loads(p.read_text())
    files = {} if per_shard_studio(cfg) else {layout.CALIBRATION: _sha256(out / layout.CALIBRATION)}
    for r in records.values():
        files.update(r["files"])
        files[f"{r['subject']}/{r['seq']}/{layout.SHARD_RECORD}"] = _sha256(out / r["subject"] / r["seq"] / layout.SHARD_RECORD)
    man = {
        "format": MANIFEST_FORMAT,
        "generator": "totalcap generate",
        "config": cfg.to_json(),
        "config_sha256": cfg.digest(),
        "seed": cfg.seed,
        "versions": _versions(),
        "fps": cfg.fps,
        "gt_ori_quat_order": cfg.quat_order,
        "gt_ori_convention": "tc-solved",
        "conventions": {
            "gt_skel_gbl_pos.txt": "inches, Vicon world Y up",
            "gt_skel_gbl_ori.txt": f"global joint rotations in the Vicon Y-up frame, bone frames of the solved "
                                   f"skeleton's rest pose (tc-solved: X right, Y back, Z down), "
                                   f"quaternion order {cfg.quat_order}",
            "sensors": "quat w x y z sensor->Xsens global (Z up, X magnetic north); acc m/s^2 sensor frame incl. "
                       "gravity; gyro rad/s; mag in Earth-field units; a lost sample repeats the previous one",
            "calib_imu": "Name x y z w; R_bone_vicon = R_ref @ R_imu @ R_ib.T",
            "mattes": "FFV1 grey 8 bit, foreground probability x 255, frame i = ground-truth line i",
            "bvh": "the played motion on the subject skeleton: inches, Y up, ZXY, root 6 channels",
        },
        "calibration": _calibration_record(cfg),
        "subjects": {f"S{i}": _subject_record(cfg, i) for i in subject_indices(cfg)},
        "planned": [s.key for s in shards],
        "shards": records,
        "skipped": skipped,
        "files": dict(sorted(files.items())),
    }
    atomic_write_text(out / layout.MANIFEST, json.dumps(man, indent=1, sort_keys=True) + "\n")
    return man


def _done(cfg: GenerateConfig, shard: Shard, log) -> bool:
    """Whether ``shard`` is finished in ``cfg.out`` (its ``shard.json`` is there). A record that
    does not parse (truncated, not UTF-8, not a JSON object) is removed, so the shard is redone,
    and ``log`` says so naming the file; a record of another configuration raises UserError."""
    p = Path(cfg.out) / shard.subject / shard.seq / layout.SHARD_RECORD
    if not p.is_file():
        return False
    try:
        rec = json.loads(p.read_text(encoding="utf-8"))
        if not isinstance(rec, dict):
            raise ValueError(f"a JSON {type(rec).__name__}, not an object")
    except ValueError as e:           # JSONDecodeError and UnicodeDecodeError included
        log(f"warning: {p}: not a valid shard record ({e}); redoing shard {shard.key}")
        p.unlink()
        return False
    if rec.get("config_sha256") != cfg.digest():
        raise UserError(f"{cfg.out} holds {shard.key} generated with another configuration; "
                        "use a new --out or delete that folder")
    return True


def _clean_stale(out: Path) -> None:
    for sub in out.glob("S*"):
        if sub.is_dir():
            for t in sub.glob(".tmp-*"):
                shutil.rmtree(t, ignore_errors=True)


def generate(cfg: GenerateConfig, progress: bool = True, workers: int = 1, log=None, engine=None) -> Path:
    """Generate the whole dataset of ``cfg`` (resuming: finished shards are skipped).

    Args:
        progress: show a tqdm bar of frames over all shards.
        workers: processes (spawn context, each builds its own renderer); 1 = in this process.
        engine: where the shards run, a :mod:`totalcap.sim.studio.engines` engine (e.g. ``RayEngine``);
            None = ``LocalEngine(workers)``.
        log: callable for messages (default: print to stderr).

    Returns the output folder. A shard that fails (e.g. a BVH that cannot be retargeted) is
    reported and skipped; the others are still written.
    """
    from totalcap.sim.formats.calibration import write_calibration

    log = log or (lambda s: print(s, file=sys.stderr))
    out = Path(cfg.out)
    shards, skipped = plan_shards(cfg)       # bad motions and a bad rig fail here, before any output
    rig = None if cfg.rig == RANDOM_RIG else _rig(cfg)
    written_rig = None if per_shard_studio(cfg) else _written_rig(cfg, rig)
    out.mkdir(parents=True, exist_ok=True)
    for s in skipped:
        log(f"skipped motion: {s['error']}")
    _clean_stale(out)
    if written_rig is not None:
        write_calibration(out / layout.CALIBRATION, written_rig)
    todo = [s for s in shards if not _done(cfg, s, log)]
    failed: list[dict] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=sum(s.frames for s in shards), initial=sum(s.frames for s in shards if s not in todo),
                   unit="frame", desc="generate", dynamic_ncols=True)
    lock = threading.Lock()

    def finished(shard, err=None):
        with lock:
            if err is not None:
                failed.append({"source": shard.source, "shard": shard.key, "error": f"{type(err).__name__}: {err}"})
                log(f"shard {shard.key} failed and was skipped: {err}")
            write_manifest(cfg, shards, skipped + failed)

    write_manifest(cfg, shards, skipped)
    try:
        from totalcap.sim.studio.engines import LocalEngine

        (engine or LocalEngine(workers)).run(cfg, todo, bar.update if bar else None, finished, run_shard=run_shard)
    finally:
        if bar is not None:
            bar.close()
    if failed and len(failed) == len(todo) and todo:
        raise UserError(f"every shard failed; first error: {failed[0]['error']}")
    return out
