"""Ablations and noise-robustness curves: MPJPE of every row of the paper's table vs one factor.

Studies (``what``), each a list of *levels* evaluated on the test split of ``data``:

* ``cameras``: the model evaluated with subsets of the rig. For a rig of ``N`` cameras the
  counts are ``round(N/2), round(3N/4), N`` (4, 6, 8 for TotalCapture) and each subset is
  evenly spread around the ring: the cameras are ordered by the azimuth of their centres
  about the rig's centre (starting at the first camera of ``calibration.cal``, in the
  direction that follows the file's numbering), and ``k`` of them are taken at ring
  positions ``floor(i N / k)``, so 8 cameras give ``cam1,3,5,7`` and ``cam1,2,3,5,6,7``. A
  dataset whose sequences have rigs of their own (``generate --rig random``) takes, per
  level, ``k`` cameras of each sequence's rig that way, the counts those of its smallest rig.
* ``pvh-resolution``: models trained at grid sizes 16³, 30³, 48³ (the model's saved training
  config, ``estimator.grid_n`` changed, epochs times ``epochs_scale``) into
  ``OUT/pvh_n{n}/`` (resumable: :func:`totalcap.estimator.train.train`'s checkpoints); a level whose
  config equals the model's own (same training roots, ``epochs_scale=1``) reuses the model.
* ``train-volume``: 20..100 % of the training *sequences* (``TrainingConfig.train_fraction``:
  a seeded choice of ``round(f · n)``, at least one), trained into ``OUT/train_{p}/``.
* ``imu-noise``: test data regenerated with the IMU error model scaled (:func:`scale_imu_errors`,
  0, 0.5, 1, 2, 4 × the ``'xsens'`` preset); ``matte-noise``: with ``MatteNoise.scaled(f)`` of
  the ``'default'`` preset (0, 0.5, 1, 2, 3; it scales the written calibration's error too).
  Everything else comes from ``data/manifest.json`` (motions, subjects, seed, resolution, rig),
  so the motions, bodies and the other modality's streams are those of ``data`` byte for
  byte (the generator draws IMU and matte noise from separate seeded streams). Only the
  split's sequences are generated (the other shards are left out of the run), into
  ``OUT/data_<what>_<f>/``; a level whose config equals ``data``'s own evaluates ``data``.
  Cost: one generator run of the test shards per level. ``max_frames`` caps it, for every
  level alike; the generator centres each motion on its (capped) root path, so capped levels
  are comparable with each other but not frame for frame with ``data``. The generated
  manifests still list every shard under ``planned``; only the split's are in ``shards``.

Outputs under ``OUT``: ``<what>/<level>.json`` (the full :func:`totalcap.estimator.evaluate.evaluate`
document of each level, plus a ``study`` record), and the summary ``<what>.json``,
``<what>.md`` (tables: rows = methods, columns = levels, MPJPE in mm) and ``<what>.png``.
Resumable: a level whose JSON exists is read back, not recomputed (it must have been made
from the same model, data and settings, else :class:`~totalcap.sim.core.errors.UserError`).

How the generator is given a scaled error model: :mod:`totalcap.sim.studio.generate` looks noise models up by
name in ``totalcap.sim.studio.imu.IMU_PRESETS`` / ``totalcap.sim.studio.render.MATTE_PRESETS``, so the scaled models are
registered there under names such as ``'xsens*0.5'`` for the duration of the run (in this
process: the run uses one worker) and the name goes into the generated manifest.
"""
from __future__ import annotations

import contextlib
import json
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Callable

import numpy as np

from totalcap.sim.core.errors import UserError, atomic_path, atomic_write_text

from totalcap.estimator.evaluate import METRICS, evaluate, select_sequences
from totalcap.estimator.metrics import ROW_TITLES, ROWS
from totalcap.estimator.model import BUNDLED_DIR, MODEL_FILE, TotalCaptureModel, save_json
from totalcap.sim.studio.imu import IMU_ERROR_FIELDS, MAX_PACKET_LOSS  # noqa: F401  (re-exported: the scaled fields)

WHATS = ("cameras", "pvh-resolution", "train-volume", "imu-noise", "matte-noise")
DEFAULT_LEVELS = {
    "cameras": None,                       # round(N/2), round(3N/4), N of the rig
    "pvh-resolution": (16, 30, 48),        # voxels per grid edge
    "train-volume": (0.2, 0.4, 0.6, 0.8, 1.0),
    "imu-noise": (0.0, 0.5, 1.0, 2.0, 4.0),  # x the 'xsens' preset
    "matte-noise": (0.0, 0.5, 1.0, 2.0, 3.0),  # x the 'default' preset
}
NOISE_BASE = {"imu-noise": "xsens", "matte-noise": "default"}
X_LABELS = {"cameras": "number of cameras", "pvh-resolution": "PVH grid (voxels per edge)",
            "train-volume": "training data (% of sequences)", "imu-noise": "IMU error scale (x 'xsens' preset)",
            "matte-noise": "matte noise scale (x 'default' preset)"}
TITLES = {"cameras": "Camera count", "pvh-resolution": "PVH resolution", "train-volume": "Training volume",
          "imu-noise": "IMU noise robustness", "matte-noise": "Matte noise robustness"}


# ---------------------------------------------------------------------------
# Building blocks
# ---------------------------------------------------------------------------
def scale_imu_errors(model, factor: float):
    """:meth:`totalcap.sim.studio.imu.ImuErrorModel.scaled`: every error magnitude
    (:data:`IMU_ERROR_FIELDS`) times ``factor`` (>= 0), the packet-loss fraction capped at
    :data:`MAX_PACKET_LOSS`; the calibration procedure (``calib_pose``) kept."""
    return model.scaled(factor)


def camera_counts(n: int) -> list[int]:
    """Default camera counts of the ``cameras`` study for an ``n``-camera rig: round(n/2), round(3n/4), n."""
    return sorted({max(1, int(math.floor(n * f + 0.5))) for f in (0.5, 0.75, 1.0)})


def ring_order(cams) -> list[int]:
    """Indices of ``cams`` (:class:`totalcap.sim.core.camera.Camera`, world Z up) in order around the rig:
    by the azimuth of the camera centres about their mean, starting at ``cams[0]``, in the
    direction that best follows the list's order (file order where centres coincide)."""
    c = np.array([cam.center for cam in cams], float)
    xy = c[:, :2] - c[:, :2].mean(0)
    if len(cams) < 3 or np.linalg.norm(xy, axis=1).min() < 1e-6:
        return list(range(len(cams)))
    az = np.arctan2(xy[:, 1], xy[:, 0])
    ccw = list(np.argsort((az - az[0]) % (2 * np.pi), kind="stable"))
    cw = [ccw[0]] + ccw[:0:-1]
    follows = lambda order: sum(int(b == a + 1) for a, b in zip(order, order[1:]))
    return [int(i) for i in (cw if follows(cw) > follows(ccw) else ccw)]


def camera_subsets(cams, counts=None) -> dict[int, list[str]]:
    """``{k: camera names}``: ``k`` cameras evenly spread around the ring (see the module
    docstring), names in the list's order; ``counts`` default :func:`camera_counts`."""
    n = len(cams)
    counts = camera_counts(n) if counts is None else [int(k) for k in counts]
    bad = [k for k in counts if not 1 <= k <= n]
    if bad:
        raise UserError(f"cameras study: counts {bad} are not between 1 and the rig's {n} cameras")
    ring = ring_order(cams)
    out = {}
    for k in counts:
        picked = sorted(ring[(i * n) // k] for i in range(k))
        out[k] = [cams[i].name for i in picked]
    return out


@contextlib.contextmanager
def registered_presets(imu: dict | None = None, matte: dict | None = None):
    """Temporarily add named error models to ``totalcap.sim.studio.imu.IMU_PRESETS`` / ``totalcap.sim.studio.render.MATTE_PRESETS``
    (how :mod:`totalcap.sim.studio.generate`, which takes preset names, is given scaled models); a name already
    there must hold the same model."""
    from totalcap.sim.studio import imu as imu_mod
    from totalcap.sim.studio import render as render_mod

    added = []
    try:
        for table, extra in ((imu_mod.IMU_PRESETS, imu or {}), (render_mod.MATTE_PRESETS, matte or {})):
            for name, model in extra.items():
                if name in table:
                    if table[name] != model:
                        raise RuntimeError(f"preset {name!r} already exists with other values")
                    continue
                table[name] = model
                added.append((table, name))
        yield
    finally:
        for table, name in added:
            table.pop(name, None)


def scaled_preset(what: str, factor: float) -> tuple[str, object]:
    """(preset name, error model) of the noise study ``what`` at ``factor`` x its base preset.
    The name is an existing preset's when the model equals it (``'xsens'`` at 1, ``'none'`` at 0
    for mattes), else ``'<base>*<factor>'``."""
    from totalcap.sim.studio.imu import IMU_PRESETS
    from totalcap.sim.studio.render import MATTE_PRESETS

    base = NOISE_BASE[what]
    table = IMU_PRESETS if what == "imu-noise" else MATTE_PRESETS
    if not factor >= 0:
        raise UserError(f"{what}: levels must be >= 0, got {factor}")
    model = scale_imu_errors(table[base], factor) if what == "imu-noise" else table[base].scaled(float(factor))
    for name, m in table.items():
        if m == model and "*" not in name:
            return name, model
    return f"{base}*{float(factor):.10g}", model


def dataset_generate_config(data, out):
    """The :class:`totalcap.sim.studio.generate.GenerateConfig` of the dataset ``data`` (from its ``manifest.json``),
    writing to ``out``."""
    from totalcap.sim.studio.generate import GenerateConfig

    p = Path(data) / "manifest.json"
    if not p.is_file():
        raise UserError(f"{data}: no manifest.json; the noise studies regenerate the test data and need a dataset "
                        "written by `totalcap generate`")
    try:
        man = json.loads(p.read_text())
        d = dict(man["config"])
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise UserError(f"{p}: not a generator manifest ({type(e).__name__}: {e})") from None
    known = {f.name for f in fields(GenerateConfig)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise UserError(f"{p}: generator settings this version does not know: {unknown}")
    d["motions"] = tuple(d.get("motions", ("procedural",)))
    if "resolution" in d:
        d["resolution"] = tuple(d["resolution"])
    for m in d["motions"]:
        if m not in ("procedural", "procedural-extra") and not Path(m).exists():
            raise UserError(f"{p}: the dataset's motion source {m} is not there (relative paths are relative to "
                            "where `totalcap generate` ran: run the study from there)")
    if d.get("noise_scale") is not None:
        d["noise_scale"] = tuple(d["noise_scale"])
    if d.get("rig") and d["rig"] != "random" and not Path(d["rig"]).exists():
        raise UserError(f"{p}: the dataset's rig {d['rig']} is not there")
    return GenerateConfig(**{**d, "out": str(out)}), man


class _SplitEngine:
    """A generator engine that runs only the shards of ``sequences`` (None = all), in this
    process, with its own progress bar."""

    def __init__(self, sequences, progress: bool):
        self.sequences = None if sequences is None else {s.lower() for s in sequences}
        self.progress = progress

    def run(self, cfg, shards, progress, finished, run_shard=None):
        from totalcap.sim.studio.engines import LocalEngine

        todo = [s for s in shards if self.sequences is None or s.seq.lower() in self.sequences]
        bar = None
        if self.progress and todo:
            from tqdm import tqdm

            bar = tqdm(total=sum(s.frames for s in todo), unit="frame", desc=f"generate {Path(cfg.out).name}",
                       leave=False)
        try:
            LocalEngine(1).run(cfg, todo, bar.update if bar is not None else None, finished, run_shard=run_shard)
        finally:
            if bar is not None:
                bar.close()


def generate_noise_dataset(data, what: str, factor: float, out, *, split: str = "test",
                           max_frames: int | None = None, progress: bool = True, log=print) -> Path:
    """The dataset ``data`` regenerated at ``factor`` x the base noise of ``what`` (only the
    ``split``'s sequences), in ``out``; returns ``data`` itself when the config is ``data``'s own. A
    dataset drawn with ``--noise-scale`` is regenerated without it (every sequence at the level)."""
    from totalcap.sim.studio.generate import generate
    from totalcap.sim.core.topology import TEST_SEQUENCES

    cfg, man = dataset_generate_config(data, out)
    name, model = scaled_preset(what, factor)
    cfg = replace(cfg, **{"imu_noise" if what == "imu-noise" else "matte_noise": name})
    if cfg.noise_scale is not None:         # a level is the preset times its factor, not a random draw of it
        log(f"{what} x{factor:g}: {data} scales its noise per sequence ({cfg.noise_scale[0]:g}:{cfg.noise_scale[1]:g}); "
            "the study's levels are the preset times the factor, every sequence alike")
        cfg = replace(cfg, noise_scale=None)
    if max_frames is not None:
        cfg = replace(cfg, max_frames=int(max_frames) if cfg.max_frames is None else min(cfg.max_frames, max_frames))
    if cfg.digest() == man.get("config_sha256"):
        log(f"{what} x{factor:g}: the generator config of {data} itself ({name!r}): evaluating it")
        return Path(data)
    reg = {name: model}
    with registered_presets(imu=reg if what == "imu-noise" else None, matte=reg if what == "matte-noise" else None):
        generate(cfg, progress=False, log=log, engine=_SplitEngine(TEST_SEQUENCES if split == "test" else None,
                                                                    progress))
    return Path(out)


def _model_file(model) -> Path:
    p = BUNDLED_DIR if str(model) == "bundled" else Path(model)
    return p / MODEL_FILE if p.is_dir() else p


def _sha256(path: Path) -> str:
    from totalcap.sim.core.errors import file_sha256

    return file_sha256(path)


def _same_training(a: dict, b: dict) -> bool:
    """Training configs equal up to the device (which changes no result we compare)."""
    return {k: v for k, v in a.items() if k != "device"} == {k: v for k, v in b.items() if k != "device"}


# ---------------------------------------------------------------------------
# The study
# ---------------------------------------------------------------------------
@dataclass
class Level:
    """One point of a study: ``id`` (file name), ``x`` (plot abscissa), ``label`` (table column),
    ``info`` (saved with the result), ``compute() -> evaluate document``."""

    id: str
    x: float
    label: str
    compute: Callable[[], dict]
    info: dict = field(default_factory=dict)


@dataclass
class _Ctx:
    what: str
    data: Path
    model_path: Path
    out: Path
    split: str
    progress: bool
    log: Callable
    epochs_scale: float
    device: str | None
    train_data: list[Path] | None
    max_frames: int | None
    _model: TotalCaptureModel | None = None

    @property
    def model(self) -> TotalCaptureModel:
        if self._model is None:
            self._model = TotalCaptureModel.load(self.model_path)
        return self._model

    def evaluate(self, data, model=None, cameras=None) -> dict:
        # align='start': every level is scored on the same frames (a measured IMU lag would trim
        # each noise level's streams differently and move the rows that did not change)
        return evaluate(data, model or self.model, cameras=cameras, split=self.split, align="start",
                        progress=self.progress, log=self.log)


def same_rig(a, b, tol: float = 1e-6) -> bool:
    """Whether two camera lists are the same rig: the same names, centres within ``tol`` metres."""
    return [c.name for c in a] == [c.name for c in b] and all(
        np.allclose(x.center, y.center, atol=tol) for x, y in zip(a, b))


def _camera_levels(ctx: _Ctx, levels) -> list[Level]:
    """One level per camera count. One rig for the whole split: the same named subset everywhere;
    sequences with rigs of their own (``generate --rig random``): each sequence's own subset of that
    many cameras, evenly spread round its ring, the counts defaulting to those of its smallest rig."""
    from totalcap.sim.formats.totalcapture import load_sequence

    refs = select_sequences(ctx.data, ctx.split)
    rigs = {f"{r.subject}/{r.seq}": load_sequence(ctx.data, r.subject, r.seq).cameras for r in refs}
    if not all(rigs.values()):
        bad = next(k for k, v in rigs.items() if not v)
        raise UserError(f"{ctx.data}: {bad} has no camera calibration: the cameras study needs mattes and "
                        "calibration.cal")
    first = next(iter(rigs.values()))
    out = []
    if all(same_rig(first, r) for r in rigs.values()):
        for k, names in camera_subsets(first, levels).items():
            spec = ",".join(names)
            out.append(Level(f"cams{k}", k, str(k), lambda spec=spec: ctx.evaluate(ctx.data, cameras=spec),
                             {"cameras": names}))
        return out
    key, smallest = min(rigs.items(), key=lambda kv: len(kv[1]))
    try:
        counts = list(camera_subsets(smallest, levels))
    except UserError as e:
        raise UserError(f"{e} (the smallest rig of the split, {key}'s)") from None
    for k in counts:
        pick = lambda cams, k=k: camera_subsets(cams, [k])[k]
        out.append(Level(f"cams{k}", k, str(k), lambda pick=pick: ctx.evaluate(ctx.data, cameras=pick),
                         {"cameras": f"{k} of each sequence's own rig"}))
    return out


def _training_base(ctx: _Ctx):
    from totalcap.estimator.train import TrainingConfig

    tr = ctx.model.meta.get("training")
    if not isinstance(tr, dict):
        raise UserError(f"{ctx.model_path}: the model carries no training config (meta['training']); the "
                        f"{ctx.what} study retrains it and needs one")
    base = TrainingConfig.from_dict(tr, f"{ctx.model_path} meta['training']")
    if ctx.train_data:
        roots = [Path(r) for r in ctx.train_data]
    else:
        roots = [Path(r) for r in ctx.model.meta.get("data", [])]
        if not roots or not all(r.is_dir() for r in roots):
            ctx.log(f"the model's training data ({', '.join(map(str, roots)) or 'unknown'}) is not here: "
                    f"training on {ctx.data}")
            roots = [ctx.data]
    missing = [str(r) for r in roots if not r.is_dir()]
    if missing:
        raise UserError(f"training data not found: {', '.join(missing)}")
    return base, roots


def _scaled_epochs(cfg, s: float):
    if s == 1.0:
        return cfg
    if not s > 0:
        raise UserError(f"--epochs-scale must be > 0, got {s}")
    e = lambda n: max(1, int(round(n * s)))
    return replace(cfg, cnn_epochs=e(cfg.cnn_epochs), tsp_epochs=e(cfg.tsp_epochs), fusion_epochs=e(cfg.fusion_epochs))


def _trained(ctx: _Ctx, cfg, directory: Path, roots) -> tuple[TotalCaptureModel, str]:
    """The model of training config ``cfg`` on ``roots``: the study's model when it is that one,
    a finished model in ``directory``, or trained (resuming) into ``directory``."""
    from totalcap.estimator.train import train

    meta = ctx.model.meta
    same_roots = [str(Path(r).resolve()) for r in meta.get("data", [])] == [str(r.resolve()) for r in roots]
    if same_roots and _same_training(meta.get("training", {}), cfg.to_dict()):
        ctx.log(f"  = the study's model {ctx.model_path} (same training config)")
        return ctx.model, str(ctx.model_path)
    if (directory / MODEL_FILE).exists():
        m = TotalCaptureModel.load(directory)
        if _same_training(m.meta.get("training", {}), cfg.to_dict()):
            ctx.log(f"  trained before: {directory}")
            return m, str(directory)
    ctx.log(f"  training into {directory}")
    return train(roots, directory, cfg, progress=ctx.progress, log=ctx.log), str(directory)


def _pvh_levels(ctx: _Ctx, levels) -> list[Level]:
    base, roots = _training_base(ctx)
    out = []
    for n in levels:
        n = int(n)
        if n < 4:
            raise UserError(f"pvh-resolution: grid sizes must be >= 4 voxels, got {n}")
        cfg = _scaled_epochs(replace(base, estimator=replace(base.estimator, grid_n=n)), ctx.epochs_scale)
        if ctx.device:
            cfg = replace(cfg, device=ctx.device)

        def compute(cfg=cfg, n=n):
            m, where = _trained(ctx, cfg, ctx.out / f"pvh_n{n}", roots)
            doc = ctx.evaluate(ctx.data, m)
            doc["model_dir"] = where
            return doc

        out.append(Level(f"n{n}", n, f"{n}³", compute, {"grid_n": n, "train_data": [str(r) for r in roots]}))
    return out


def _volume_levels(ctx: _Ctx, levels) -> list[Level]:
    base, roots = _training_base(ctx)
    out = []
    for f in levels:
        f = float(f)
        if not 0 < f <= 1:
            raise UserError(f"train-volume: levels are fractions in (0, 1], got {f}")
        pct = f"{100 * f:.6g}"
        cfg = _scaled_epochs(replace(base, train_fraction=f), ctx.epochs_scale)
        if ctx.device:
            cfg = replace(cfg, device=ctx.device)

        def compute(cfg=cfg, pct=pct):
            m, where = _trained(ctx, cfg, ctx.out / f"train_{pct}", roots)
            doc = ctx.evaluate(ctx.data, m)
            doc["model_dir"] = where
            doc["train_sequences"] = m.meta.get("sequences")
            return doc

        out.append(Level(f"p{pct}", 100 * f, f"{pct}%", compute,
                         {"train_fraction": f, "train_data": [str(r) for r in roots]}))
    return out


def _noise_levels(ctx: _Ctx, levels) -> list[Level]:
    dataset_generate_config(ctx.data, ctx.out)          # fail early without a usable manifest
    out = []
    for f in levels:
        f = float(f)
        name, _ = scaled_preset(ctx.what, f)

        def compute(f=f):
            d = generate_noise_dataset(ctx.data, ctx.what, f, ctx.out / f"data_{ctx.what}_{f:g}", split=ctx.split,
                                       max_frames=ctx.max_frames, progress=ctx.progress, log=ctx.log)
            doc = ctx.evaluate(d)
            doc["data_dir"] = str(d)
            return doc

        out.append(Level(f"x{f:g}", f, f"x{f:g}", compute, {"factor": f, "preset": name}))
    return out


_PLANNERS = {"cameras": _camera_levels, "pvh-resolution": _pvh_levels, "train-volume": _volume_levels,
             "imu-noise": _noise_levels, "matte-noise": _noise_levels}


def _level_row(level, head: str, out: Path, path: Path, key: dict, log) -> dict:
    """One level of a study: its result JSON ``path`` (computed now, or read back when an
    earlier run with the same ``key`` wrote it) summed up as a row of the summary document."""
    if path.exists():
        doc = json.loads(path.read_text())
        if doc.get("study", {}).get("key") != key:
            raise UserError(f"{path} holds a result of another model, dataset or setting; use another --out "
                            "or delete it")
        log(f"{head}: done before ({path})")
    else:
        log(f"{head}: running")
        doc = level.compute()
        doc["study"] = {"key": key, "id": level.id, "x": level.x, "label": level.label, **level.info}
        save_json(path, doc)
    entry = {"id": level.id, "x": level.x, "label": level.label, "frames": doc.get("frames"),
             "result": str(path.relative_to(out)), **level.info}
    for metric in METRICS:
        entry[metric] = {r: (doc[metric].get(r) or {}).get("mean") for r in ROWS}
    log(f"{head}: " + ", ".join(f"{r} {_mm(entry['mpjpe_mm'][r])}" for r in ROWS) + " (MPJPE mm)")
    return entry


def run_study(what: str, data, model="bundled", out="study", *, levels=None, epochs_scale: float = 1.0,
              device: str | None = None, train_data=None, max_frames: int | None = None, split: str = "test",
              progress: bool = True, log=print) -> dict:
    """Run the study ``what`` (one of :data:`WHATS`) and write its outputs under ``out``.

    Args:
        data: dataset root (TotalCapture layout) whose ``split`` is evaluated; the noise studies
            need its ``manifest.json``.
        model: model directory (or file, or ``'bundled'``).
        levels: the study's levels (default :data:`DEFAULT_LEVELS`): camera counts, grid sizes,
            training fractions in (0, 1], or noise scale factors.
        epochs_scale: multiplies the epochs of every stage of the retrained models.
        device: training device override for the retrained models ('cpu', 'cuda').
        train_data: training roots of the retrained models (default: the model's own, else ``data``).
        max_frames: cap on the frames of the regenerated noise datasets.
    Returns the summary document (also ``out/<what>.json``): ``levels[i]`` has ``id``, ``x``,
    ``label``, ``frames``, ``result`` (the level's JSON, relative to ``out``) and per metric of
    :data:`totalcap.estimator.evaluate.METRICS` ``{row: mean MPJPE mm or None}``.
    """
    if what not in WHATS:
        raise UserError(f"--what: unknown study {what!r}; choose from {', '.join(WHATS)}")
    if split not in ("test", "all"):
        raise UserError(f"--split must be 'test' or 'all', got {split!r}")
    data, out = Path(data), Path(out)
    if not data.is_dir():
        raise UserError(f"--data {data}: not a directory")
    mfile = _model_file(model)
    if not mfile.exists():
        TotalCaptureModel.load(model)                     # raises the loader's UserError (with its hint)
    ctx = _Ctx(what, data, Path(model) if str(model) != "bundled" else BUNDLED_DIR, out, split, progress, log,
               float(epochs_scale), device, None if not train_data else [Path(r) for r in train_data], max_frames)
    lv = DEFAULT_LEVELS[what] if levels is None else tuple(levels)
    if lv is not None and not len(lv):
        raise UserError("--levels: give at least one level")
    plan = _PLANNERS[what](ctx, lv)
    key_base = {"what": what, "model_sha256": _sha256(mfile), "data": str(data.resolve()), "split": split}
    if what in ("pvh-resolution", "train-volume"):
        key_base["epochs_scale"] = float(epochs_scale)
    if what in NOISE_BASE:
        key_base["max_frames"] = max_frames
    rows = [_level_row(level, f"[{what} {i}/{len(plan)}] {level.label}", out, out / what / f"{level.id}.json",
                       {**key_base, "level": level.id, "info": level.info}, log)
            for i, level in enumerate(plan, 1)]
    summary = {"what": what, "title": TITLES[what], "x_label": X_LABELS[what], "data": str(data),
               "model": str(ctx.model_path), "split": split, "rows": list(ROWS), "levels": rows,
               "notes": _NOTES[what]}
    save_json(out / f"{what}.json", summary)
    md = format_markdown(summary)
    atomic_write_text(out / f"{what}.md", md)
    plot_study(summary, out / f"{what}.png")
    log(md)
    log(f"written: {out / (what + '.json')}, {out / (what + '.md')}, {out / (what + '.png')}")
    return summary


_NOTES = {
    "cameras": "Subsets evenly spread around the ring (azimuth order from the first camera): 8 cameras give "
               "cam1,3,5,7 / cam1,2,3,5,6,7 / all. The PVH needs ceil(0.75 C) views of the C used.",
    "pvh-resolution": "One model per grid size, trained with the model's training config (grid_n changed, "
                      "epochs x epochs_scale) on the same training data.",
    "train-volume": "train_fraction of the training *sequences* (seeded choice, at least one), one model each.",
    "imu-noise": "Test data regenerated from the dataset's manifest with every IMU error magnitude x the level "
                 "(0 keeps the T-pose calibration procedure); mattes unchanged.",
    "matte-noise": "Test data regenerated from the dataset's manifest with MatteNoise('default').scaled(level) "
                   "(the written calibration's error scales too); IMU streams unchanged.",
}


def _mm(v) -> str:
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.1f}"


def format_markdown(summary: dict) -> str:
    """Markdown of a study summary: one table per metric, rows = methods, columns = levels (mm)."""
    titles = {"mpjpe_mm": "MPJPE (mm), 21 joints, absolute", "mpjpe_rel_mm": "MPJPE (mm), 21 joints, root-relative",
              "mpjpe16_mm": "MPJPE (mm), 16 joints, absolute"}
    lv = summary["levels"]
    parts = [f"# {summary['title']}: {summary['x_label']}", "",
             f"Model `{summary['model']}`, data `{summary['data']}` ({summary['split']} split). {summary['notes']}"]
    for metric, title in titles.items():
        parts += ["", f"## {title}", "", "| Approach | " + " | ".join(l["label"] for l in lv) + " |",
                  "|---|" + "---:|" * len(lv)]
        for r in summary["rows"]:
            parts.append(f"| {ROW_TITLES.get(r, r)} | " + " | ".join(_mm(l[metric][r]) for l in lv) + " |")
    if summary["what"] == "cameras":
        parts += ["", "Cameras: " + "; ".join(
            f"{l['label']}: {l['cameras'] if isinstance(l['cameras'], str) else ','.join(l['cameras'])}" for l in lv)]
    return "\n".join(parts) + "\n"


def plot_study(summary: dict, path) -> None:
    """MPJPE (absolute and root-relative, mm) vs level, one line per available row (PNG, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lv = summary["levels"]
    x = np.array([l["x"] for l in lv], float)
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, metric, title in zip(axes, ("mpjpe_mm", "mpjpe_rel_mm"), ("absolute", "root-relative")):
        for r in summary["rows"]:
            y = np.array([np.nan if l[metric][r] is None else l[metric][r] for l in lv], float)
            if np.isfinite(y).any():
                ax.plot(x, y, marker="o", label=ROW_TITLES.get(r, r))
        ax.set_xlabel(summary["x_label"])
        ax.set_ylabel("MPJPE (mm)")
        ax.set_title(f"{summary['title']} ({title})")
        ax.set_xticks(x)
        ax.set_xticklabels([l["label"] for l in lv])
        ax.grid(True, alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    if handles:
        axes[0].legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


__all__ = ["WHATS", "DEFAULT_LEVELS", "run_study", "scale_imu_errors", "camera_counts", "camera_subsets",
           "ring_order", "scaled_preset", "registered_presets", "generate_noise_dataset", "format_markdown",
           "plot_study"]
