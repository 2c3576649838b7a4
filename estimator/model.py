"""The whole Total Capture estimator as one object, and running it on a sequence.

:class:`TotalCaptureModel` bundles the 3D CNN (visual branch), the two TSP LSTMs and
the fusion layer with the configuration they were trained with; the inertial
branch (calibration + forward kinematics) learns only the optional ``bones`` component
(:mod:`totalcap.estimator.bone_model`: the bones without a sensor; without it, fixed rules).

:func:`run_sequence` gives every row of the paper's table for one dataset
:class:`~totalcap.sim.formats.totalcapture.Sequence` (synthetic or real, the same code):

* ``pvh``: mattes -> subject-centred PVH -> CNN (averaged over ``EstimatorConfig.cnn_views``
  symmetric views of the volume) -> 21 joints (world, metres, Z up);
* ``imu``: calibrated IMU orientations -> FK with the subject's bone lengths, placed
  at the visual branch's root (the IMUs give no position); where the visual branch has no
  trustworthy estimate (no hull, or the body mostly out of the views) the root comes from the
  IMUs (foot contact plus an optional learned root velocity, :mod:`totalcap.estimator.imu_root`)
  and is blended back onto the visual root when the cameras see the subject again
  (``info["imu_only_frames"]``: count and ranges);
* ``imu_rules``, only with a ``bones`` component: the ``imu`` row with the rule bones (the baseline);
* ``pvh_tsp``, ``imu_tsp``: each refined by its causal LSTM;
* ``fused_mean``, ``fused_dl``: the two TSP outputs fused; Fused-DL then put on the floor
  where a foot is down (:mod:`totalcap.estimator.contact`, ``EstimatorConfig.floor_contact``).

A modality the sequence lacks is None; frames where a modality is unusable (no hull, the
body mostly out of the views, every IMU sample lost) are NaN in that row and flagged, and
the fused rows fall back to the other modality there.
"""
from __future__ import annotations

import json
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from totalcap.sim.core.errors import ModalityUnavailable, UserError, atomic_path
from totalcap.sim.core.topology import TC_JOINTS, TC_SENSORS

from totalcap.estimator.bone_model import BoneModel
from totalcap.estimator.fusion import FusionConfig, FusionLayer, apply_fusion, fuse_mean
from totalcap.estimator.imu_root import RootVelocityConfig, RootVelocityNet
from totalcap.estimator.temporal import TSP, TSPConfig, apply_tsp
from totalcap.estimator.volumetric import VolumetricPoseNet

BUNDLED_DIR = Path(__file__).resolve().parent.parent / "humanoid_models" / "bundled"
MODEL_FILE = "model.pt"


@dataclass
class EstimatorConfig:
    """What is needed at inference time (saved inside the model file).

    Attributes:
        grid_n, grid_size: the CNN's subject-centred grid (voxels per edge, metres).
        min_views, drop_worst: PVH settings (see :class:`totalcap.estimator.pvh.PVHConfig`).
        calibration: the inertial branch's calibration source ('auto': the files when
            present, else estimated from the calibration pose at the start).
        calib_seconds: length of that calibration pose.
        bone_posture: the bones without a sensor take the subject's posture measured on the
            ground truth of the calibration frames, as the bone lengths are, when the sequence has
            it (``'auto'``; :func:`totalcap.estimator.inertial.bone_posture`), or never (``'none'``).
        floor_contact: put Fused-DL's skeleton on the floor where a foot is down
            (:mod:`totalcap.estimator.contact`; needs the inertial foot orientations).
        floor_z: the floor's height in the world (the generator and TotalCapture's Vicon frame: 0).
        cnn_views: symmetric views of each PVH volume the CNN's answers are averaged over
            (:class:`totalcap.estimator.volumetric.SymmetricViews`: 1, 2, 4 or 8).
        imu_root: the IMU skeleton's root where the visual branch has no trustworthy estimate
            (:mod:`totalcap.estimator.imu_root`): ``'auto'`` foot contact plus the model's learned
            root velocity (contact alone without one), ``'contact'`` foot contact alone,
            ``'hold'`` the last visual root held.
        root_blend_s: seconds over which the IMU root is blended back onto the visual root.
        imu_anchor: how the IMU skeleton is laid on a visual estimate
            (:func:`totalcap.estimator.imu_root.visual_anchor`): ``'joints'`` the translation that
            best fits it to all the visual joints, ``'hips'`` at the visual Hips.
        root_close: spread that correction over the frames without vision instead (not causal:
            :func:`totalcap.estimator.imu_root.root_trajectory` ``close``).
        imu_view_fraction: the visual estimate also counts only where the IMU skeleton, placed at
            the visual root, has its root and this fraction of its joints in view (the CNN's
            joints of a cut hull are drawn inwards; the IMU skeleton's are not); None: no such test.
        root_fit: correct the IMU root's steps by a scale and a turn fitted to the cameras' root on
            the trusted frames before (:class:`totalcap.estimator.imu_root.StepFit`).
        view_margin: a visual estimate counts only where its root and half of its joints, and
            the points this many metres beside them, are seen by ``min_views`` cameras
            (:func:`totalcap.estimator.imu_root.visual_trust`); None: wherever there is a hull.
    """

    grid_n: int = 30
    grid_size: float = 2.4
    min_views: int | None = None
    drop_worst: int = 0
    calibration: str = "auto"
    calib_seconds: float = 1.0
    bone_posture: str = "auto"
    floor_contact: bool = True
    floor_z: float = 0.0
    cnn_views: int = 1
    imu_root: str = "auto"
    root_blend_s: float = 0.5
    imu_anchor: str = "hips"
    root_close: bool = False
    root_fit: bool = True
    imu_view_fraction: float | None = 1.0
    view_margin: float | None = 0.1


@dataclass
class TotalCaptureModel:
    cnn: VolumetricPoseNet | None
    tsp_vis: TSP | None
    tsp_imu: TSP | None
    fusion: FusionLayer | None
    config: EstimatorConfig = field(default_factory=EstimatorConfig)
    meta: dict = field(default_factory=dict)
    root_vel: RootVelocityNet | None = None    # optional: the learned root velocity (imu_root)
    bones: BoneModel | None = None             # optional: the learned bones without sensors (bone_model)

    # -- persistence -----------------------------------------------------------
    def state(self) -> dict:
        from totalcap.estimator.tensor_files import to_plain

        return {
            "format": "totalcap-model-1",
            "config": asdict(self.config),
            "cnn": None if self.cnn is None else {"config": self.cnn.config, "state": self.cnn.state_dict()},
            "tsp_vis": None if self.tsp_vis is None else {"config": asdict(self.tsp_vis.cfg),
                                                          "state": self.tsp_vis.state_dict()},
            "tsp_imu": None if self.tsp_imu is None else {"config": asdict(self.tsp_imu.cfg),
                                                          "state": self.tsp_imu.state_dict()},
            "fusion": None if self.fusion is None else {"config": asdict(self.fusion.cfg),
                                                        "state": self.fusion.state_dict()},
            "meta": to_plain(self.meta),     # loadable with weights_only (dataclasses -> dicts, ...)
            **({} if self.root_vel is None else {"root_vel": {"config": asdict(self.root_vel.cfg),
                                                              "state": self.root_vel.state_dict()}}),
            **({} if self.bones is None else {"bones": self.bones.state()}),
        }

    def save(self, directory: str | Path) -> Path:
        """Write ``directory/model.pt`` atomically (weights + configs + meta)."""
        path = Path(directory) / MODEL_FILE
        with atomic_path(path, suffix=".pt") as tmp:
            torch.save(self.state(), tmp)
        return path

    @classmethod
    def from_state(cls, ck: dict) -> "TotalCaptureModel":
        def mk(entry, ctor):
            if entry is None:
                return None
            m = ctor(entry["config"])
            m.load_state_dict(entry["state"])
            return m.eval()

        return cls(
            cnn=mk(ck.get("cnn"), lambda c: VolumetricPoseNet(**c)),
            tsp_vis=mk(ck.get("tsp_vis"), lambda c: TSP(TSPConfig(**c))),
            tsp_imu=mk(ck.get("tsp_imu"), lambda c: TSP(TSPConfig(**c))),
            fusion=mk(ck.get("fusion"), lambda c: FusionLayer(FusionConfig(**c))),
            config=EstimatorConfig(**ck.get("config", {})),
            meta=ck.get("meta", {}),
            root_vel=mk(ck.get("root_vel"), lambda c: RootVelocityNet(RootVelocityConfig(**c))),
            bones=None if ck.get("bones") is None else BoneModel.from_state(ck["bones"]),
        )

    @classmethod
    def load(cls, where: str | Path) -> "TotalCaptureModel":
        """From a model directory (or file), or ``'bundled'`` for the model shipped with the package."""
        p = BUNDLED_DIR if str(where) == "bundled" else Path(where)
        if p.is_dir():
            p = p / MODEL_FILE
        if not p.exists():
            hint = " (the package ships no bundled model yet: train one with `totalcap train`)" \
                if str(where) == "bundled" else ""
            raise UserError(f"no model at {p}{hint}")
        from totalcap.estimator.tensor_files import load_tensor_file

        ck = load_tensor_file(p)             # weights_only: tensors and plain containers, nothing run
        if ck.get("format") != "totalcap-model-1":
            raise UserError(f"{p}: not a totalcap model file")
        try:
            return cls.from_state(ck)
        except (KeyError, TypeError, ValueError, RuntimeError) as e:   # the format tag, other contents
            raise UserError(f"{p}: not a usable totalcap model ({type(e).__name__}: {e})") from None


# ---------------------------------------------------------------------------
# Running on a sequence
# ---------------------------------------------------------------------------
def _hold_fill(x: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Fill frames that are not ``ok`` with the nearest earlier ok frame (the first ok one before it)."""
    x = np.array(x, float, copy=True)
    if not ok.any():
        return x
    idx = np.where(ok, np.arange(len(ok)), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(ok))
    idx[idx < 0] = first
    return x[idx]


@dataclass
class SequenceOutput:
    """All rows for one sequence: ``rows[name] (T, 21, 3)`` metres (None = modality absent)."""

    key: str
    rows: dict
    vis_ok: np.ndarray | None
    imu_ok: np.ndarray | None
    gt: np.ndarray | None
    info: dict = field(default_factory=dict)


def visual_joints(model: TotalCaptureModel, seq, cameras=None, cache=None, progress=False) -> np.ndarray | None:
    """The visual branch over a whole sequence: ``(T, 21, 3)`` metres, NaN where no hull; None without mattes."""
    from totalcap.estimator.pvh import PVHConfig
    from totalcap.estimator.volumetric import predict, sequence_volumes

    if model.cnn is None or not seq.matte_paths or not seq.cameras:
        return None
    c = model.config
    cfg = PVHConfig(min_views=c.min_views, drop_worst=c.drop_worst)
    vols, centers = sequence_volumes(seq, n=c.grid_n, size=c.grid_size, cameras=cameras, cfg=cfg, cache=cache,
                                     progress=progress)
    local = predict(model.cnn, torch.from_numpy(vols), views=c.cnn_views).double().numpy()
    out = local * c.grid_size + centers[:, None, :]
    return out


def run_with_fallback(run, model: TotalCaptureModel, seq):
    """``run(model, seq)``; when a branch refuses the sequence (:class:`ModalityUnavailable`, e.g. a
    rig whose cameras do not see the floor together), ``run`` again without the visual branch, then
    without the inertial one. Returns ``(output, visual branch error or None, inertial branch error
    or None)``; re-raises when neither retry runs."""
    from dataclasses import replace

    try:
        return run(model, seq), None, None
    except ModalityUnavailable as e:
        why = f"failed: {e}"
        tries = [(replace(model, cnn=None), seq, "vis")] if model.cnn is not None and seq.matte_paths else []
        tries += [(model, replace(seq, imu=None), "imu")] if seq.imu is not None else []
        for m, s, branch in tries:
            try:
                out = run(m, s)
            except ModalityUnavailable:
                continue
            if branch == "vis":
                return out, f"the visual branch {why}", None
            return out, None, f"the inertial branch {why}"
        raise


def run_sequence(model: TotalCaptureModel, seq, *, cameras=None, cache=None, progress=False) -> SequenceOutput:
    """Every row of the paper's table for one sequence (see the module docstring)."""
    info: dict = {}
    T = seq.num_frames
    vis = visual_joints(model, seq, cameras, cache, progress)
    vis_ok = None if vis is None else np.isfinite(vis).all(axis=(1, 2))
    if vis is not None and not vis_ok.all():
        info["visual_frames_without_hull"] = int((~vis_ok).sum())
    if vis is not None:
        vis, vis_ok = _trusted_visual(model, seq, cameras, vis, vis_ok, info)
    imu = imu_ok = foot_rot = foot = imu_rules = None
    if seq.imu is not None:
        imu, imu_ok, foot_rot, foot, imu_rules, vis, vis_ok = _inertial_branch(model, seq, vis, vis_ok, info, cameras)
    if vis_ok is not None and imu_ok is not None:
        from totalcap.estimator.imu_root import frame_ranges

        alone = ~vis_ok & imu_ok
        info["imu_only_frames"] = {"count": int(alone.sum()), "ranges": frame_ranges(alone)}
    rows = _table_rows(model, vis, vis_ok, imu, imu_ok, foot_rot, foot, info, imu_rules)
    gt = None if seq.gt_pos is None else np.asarray(seq.gt_pos, float)[:T]
    return SequenceOutput(f"{seq.subject}/{seq.seq}", rows, vis_ok, imu_ok, gt, info)


def _trusted_visual(model: TotalCaptureModel, seq, cameras, vis, vis_ok, info: dict):
    """``(vis, vis_ok)`` with the frames whose estimate lies mostly outside the rig's views
    (:func:`totalcap.estimator.imu_root.visual_trust`, ``EstimatorConfig.view_margin``) made NaN and
    not ok; their count goes into ``info["visual_frames_out_of_view"]``, that of the frames partly out
    (kept) into ``info["visual_frames_partly_out_of_view"]``."""
    from totalcap.estimator.imu_root import visual_trust

    c = model.config
    cams, need = _view_cameras(model, seq, cameras)
    if c.view_margin is None or not cams:
        return vis, vis_ok
    trusted, partly = visual_trust(vis, cams, need, c.view_margin)
    if partly.any():
        info["visual_frames_partly_out_of_view"] = int(partly.sum())
    out = vis_ok & ~trusted
    if not out.any():
        return vis, vis_ok
    info["visual_frames_out_of_view"] = int(out.sum())
    vis = np.array(vis, float, copy=True)
    vis[out] = np.nan
    return vis, vis_ok & ~out


def _view_cameras(model: TotalCaptureModel, seq, cameras) -> tuple[list, int]:
    """The cameras whose mattes the visual branch uses, and how many must see a point (the PVH's)."""
    from totalcap.estimator.pvh import PVHConfig

    cams = [k for k in (seq.cameras or []) if k.name in seq.matte_paths and (cameras is None or k.name in set(cameras))]
    return cams, (PVHConfig(min_views=model.config.min_views).views_needed(len(cams)) if cams else 0)


def _inertial_view(model: TotalCaptureModel, seq, cameras, vis, vis_ok, imu, info: dict):
    """``(vis, vis_ok)`` with the frames where the IMU skeleton ``imu (T, 21, 3)``, placed at the visual
    root, is out of view (``EstimatorConfig.imu_view_fraction``) made NaN and not ok; their count in
    ``info["visual_frames_cut_by_the_views"]``."""
    from totalcap.estimator.imu_root import visual_trust

    c = model.config
    cams, need = _view_cameras(model, seq, cameras)
    if c.view_margin is None or c.imu_view_fraction is None or not cams or not vis_ok.any():
        return vis, vis_ok
    trusted, _ = visual_trust(imu, cams, need, c.view_margin, fraction=c.imu_view_fraction)
    out = vis_ok & ~trusted & np.isfinite(imu).all(axis=(1, 2))
    if not out.any() or out.sum() == vis_ok.sum():      # keep at least one visual frame to anchor the root
        return vis, vis_ok
    info["visual_frames_cut_by_the_views"] = int(out.sum())
    vis = np.array(vis, float, copy=True)
    vis[out] = np.nan
    return vis, vis_ok & ~out


def _imu_root(model: TotalCaptureModel, seq, res, root, vis_ok, foot) -> np.ndarray | None:
    """The IMU skeleton's root ``(T, 3)`` where the visual branch has no trustworthy frame
    (:mod:`totalcap.estimator.imu_root`: foot contact, plus the learned velocity when the model has
    one), the visual root elsewhere; None when nothing changes (every frame trusted, no trusted
    frame at all, ``EstimatorConfig.imu_root = 'hold'``)."""
    from totalcap.sim.core import conventions as cv

    from totalcap.estimator.contact import FEET
    from totalcap.estimator.imu_root import root_steps, root_trajectory

    c = model.config
    if c.imu_root == "hold" or vis_ok is None or vis_ok.all() or not vis_ok.any():
        return None
    fps = float(getattr(seq, "fps", 60.0) or 60.0)
    rel = res.joints - res.joints[:, :1]
    foot_rot = cv.quat_to_mat(res.bone_quat[:, list(FEET)]) if foot is not None else None
    net = model.root_vel if c.imu_root == "auto" else None
    st = root_steps(rel, fps, foot_rot=foot_rot, foot=foot, net=net)
    return root_trajectory(root, vis_ok, st["step"], st["height"], floor_z=c.floor_z if foot is None else foot.floor_z,
                           blend=int(round(c.root_blend_s * fps)), close=bool(c.root_close),
                           fit_steps=bool(c.root_fit))


def _first_root(seq, vis, vis_ok) -> tuple[np.ndarray | None, str]:
    """The IMU skeleton's root before the IMU root: the visual Hips (held over frames without), else
    the ground truth's, else None (the origin); and where it came from."""
    if vis is not None and vis_ok.any():
        return _hold_fill(vis[:, TC_JOINTS.index("Hips")], vis_ok), "visual branch (PVH)"
    if seq.gt_pos is not None:
        return np.asarray(seq.gt_pos, float)[:, 0], "ground truth (no visual branch)"
    return None, "origin (no visual branch, no ground truth)"


def _inertial_branch(model: TotalCaptureModel, seq, vis, vis_ok, info: dict, cameras=None):
    """The IMU row of :func:`run_sequence` and what floor contact needs: ``(imu (T, 21, 3),
    imu_ok (T,), foot_rot, foot, imu_rules, vis, vis_ok)`` (foot_rot and foot None without floor
    contact; ``imu_rules (T, 21, 3)``: with a bones model the joints with the rule bones, at the same
    root as ``imu``, else None; ``vis``, ``vis_ok``: the visual estimate without the frames the IMU
    skeleton finds cut by the views, :func:`_inertial_view`). The root is the
    visual estimate's (``EstimatorConfig.imu_anchor``) where it is trustworthy (``vis_ok``) and the IMUs' own
    elsewhere (:func:`_imu_root`); without a visual branch the ground truth, else the origin;
    what was done goes into ``info["imu"]``."""
    from totalcap.estimator.inertial import estimate_sequence

    root, root_src = _first_root(seq, vis, vis_ok)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        res = estimate_sequence(seq, root=root, calibration=model.config.calibration,
                                calib_seconds=model.config.calib_seconds, bones=model.bones,
                                bone_posture=model.config.bone_posture)
    imu = res.joints
    imu_ok = ~res.lost.all(axis=1)
    if vis is not None and root_src == "visual branch (PVH)":
        from totalcap.estimator.imu_root import visual_anchor

        rel = imu - root[:, None, :]
        imu = rel + _hold_fill(visual_anchor(vis, rel, model.config.imu_anchor), vis_ok)[:, None, :]
        vis, vis_ok = _inertial_view(model, seq, cameras, vis, vis_ok, imu, info)
        new_anchor = _hold_fill(visual_anchor(vis, rel, model.config.imu_anchor), vis_ok)
        imu = rel + new_anchor[:, None, :]
        root = new_anchor
    foot_rot = foot = None
    if res.skeleton is not None:
        from totalcap.sim.core import conventions as cv

        from totalcap.estimator.contact import FEET, foot_model

        calib = slice(0, max(1, int(round(model.config.calib_seconds * float(getattr(seq, "fps", 60.0) or 60.0)))))
        gt_calib = None if seq.gt_pos is None else np.asarray(seq.gt_pos, float)[calib]
        try:
            foot = foot_model(res.skeleton, gt_calib, floor_z=model.config.floor_z)
            foot_rot = cv.quat_to_mat(res.bone_quat[:, list(FEET)])
        except ValueError:                   # no forward direction: the ankles alone (imu_root)
            if model.config.floor_contact:
                raise
    new_root = None if root is None or vis is None else _imu_root(model, seq, res, root, vis_ok, foot)
    if new_root is not None:
        moved = np.any(new_root != root, axis=1)
        imu = np.array(imu, float, copy=True)
        imu[moved] += (new_root[moved] - root[moved])[:, None, :]
        how = "foot contact + learned velocity" if model.root_vel is not None and model.config.imu_root == "auto" \
            else "foot contact"
        root_src = f"{root_src}; IMUs ({how}) where it has no trustworthy estimate"
    if not model.config.floor_contact:
        foot_rot = foot = None
    info["imu"] = dict(res.info, root_source=root_src, missing_sensors=res.missing)
    if res.calib_residual_deg is not None:
        # per sensor, like calib_files_residual_deg (None for a sensor without data)
        info["imu"]["calib_residual_deg"] = {s: (round(float(x), 3) if np.isfinite(x) else None)
                                             for s, x in zip(TC_SENSORS, res.calib_residual_deg)}
    if caught:
        info["imu"]["warnings"] = [str(w.message) for w in caught]
    imu_rules = None if res.joints_rules is None else res.joints_rules + (imu - res.joints)   # imu's root
    return imu, imu_ok, foot_rot, foot, imu_rules, vis, vis_ok


def _table_rows(model: TotalCaptureModel, vis, vis_ok, imu, imu_ok, foot_rot, foot, info: dict,
                imu_rules=None) -> dict:
    """The rows of the paper's table (``pvh``, ``pvh_tsp``, ``imu``, ``imu_tsp``, ``fused_mean``,
    ``fused_dl``: ``(T, 21, 3)`` or None) from the two branches, NaN where a branch has no frame;
    with ``imu_rules`` (a bones model) also that row, the IMU row with the rule bones."""
    rows: dict = {k: None for k in ("pvh", "pvh_tsp", "imu", "imu_tsp", "fused_mean", "fused_dl")}
    if vis is not None:
        rows["pvh"] = vis
        if model.tsp_vis is not None and vis_ok.any():
            r = apply_tsp(model.tsp_vis, _hold_fill(vis, vis_ok))
            r[~vis_ok] = np.nan
            rows["pvh_tsp"] = r
    if imu is not None:
        imu = np.array(imu, float)
        imu[~imu_ok] = np.nan
        rows["imu"] = imu
        if imu_rules is not None:
            rows["imu_rules"] = np.where(imu_ok[:, None, None], imu_rules, np.nan)
        if model.tsp_imu is not None and imu_ok.any():
            r = apply_tsp(model.tsp_imu, _hold_fill(imu, imu_ok))
            r[~imu_ok] = np.nan
            rows["imu_tsp"] = r
    if rows["pvh_tsp"] is not None and rows["imu_tsp"] is not None:
        rows["fused_mean"] = fuse_mean(rows["pvh_tsp"], rows["imu_tsp"], vis_ok, imu_ok)
        if model.fusion is not None:
            rows["fused_dl"] = apply_fusion(model.fusion, rows["pvh_tsp"], rows["imu_tsp"], vis_ok, imu_ok)
            if foot is not None:
                from totalcap.estimator.contact import apply_floor_contact

                rot = np.where(imu_ok[:, None, None, None], foot_rot, np.nan)
                rows["fused_dl"] = apply_floor_contact(rows["fused_dl"], rot, foot)
                info["floor_contact"] = {"ankle_height_m": round(foot.ankle_height, 4), "floor": foot.source,
                                         "floor_z_m": foot.floor_z}
    return rows


def save_json(path, obj) -> None:
    from totalcap.sim.core.errors import atomic_write_text

    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=False) + "\n")
