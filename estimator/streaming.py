"""The whole Total Capture estimator live: one frame of mattes + one IMU sample in, every row out.

:class:`LiveEstimator` is :func:`totalcap.estimator.model.run_sequence` made causal, for a
capture running now (each output uses only the current and earlier frames):

* visual: mattes ``(C, H, W)`` -> :meth:`totalcap.estimator.volumetric.VisualEstimator.step`
  (subject-centred grid, PVH, CNN) -> ``pvh`` (21, 3); the PVH volume is rounded to
  uint8 first, as the training and :func:`~totalcap.estimator.model.visual_joints` volumes are;
* inertial: one IMU sample ``(13, 4)`` w x y z (sensor -> Xsens global) -> bone rotations
  with the calibration ``R_bone = R_ref R_imu R_ibᵀ`` -> forward kinematics with the
  subject's skeleton, laid on the visual estimate (``EstimatorConfig.imu_anchor``) -> ``imu``;
* ``pvh_tsp``, ``imu_tsp``: each branch's :class:`~totalcap.estimator.temporal.StreamingTSP`;
* ``fused_mean``, ``fused_dl``: the fusion of the two TSP outputs with the frame's flags; Fused-DL
  put on the floor where a foot is down (:mod:`totalcap.estimator.contact`, with ``foot``).

Causality is the only difference from the batch run, and it shows in three places
(each a choice a live system cannot avoid; everything else equals ``run_sequence``
to float rounding, tested):

1. a lost IMU sample holds that sensor's last valid sample (the batch run slerps
   between the valid samples around the gap, which needs the next one);
2. a frame without a trustworthy visual estimate (no hull, the body mostly out of the rig's
   views, or the IMU skeleton placed at the visual root cut by them:
   :func:`totalcap.estimator.imu_root.visual_trust`, as in the batch run) moves
   the IMU skeleton's root by the IMUs alone (foot contact plus the model's learned root
   velocity, :class:`totalcap.estimator.imu_root.LiveRoot`, ``EstimatorConfig.imu_root``),
   from the last trusted visual root, and blends it back onto the cameras' root when they
   see the subject again, as the batch run does with ``root_close`` off; but before the
   first trusted frame there is no root: the IMU rows are NaN there (the batch run
   integrates backwards from that frame), unless a root is passed to
   :meth:`LiveEstimator.step` or the estimator has no visual branch (then the origin, as
   the batch run does without ground truth);
3. the placement of the grid uses :meth:`VisualEstimator.step`'s window around the
   last centre, which gives the whole-region centre whenever the hull lies inside the
   window (it falls back to the whole region otherwise).

Units and frames: metres, Z-up internal world, quaternions w x y z, joints in
:data:`totalcap.sim.core.topology.TC_JOINTS` order.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from totalcap.sim.core.errors import ModalityUnavailable
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS

from totalcap.estimator.fusion import Reliability, apply_fusion, fuse_mean
from totalcap.estimator.metrics import ROWS as ROW_NAMES
from totalcap.estimator.model import SequenceOutput, TotalCaptureModel
from totalcap.estimator.temporal import StreamingTSP

_HIPS = TC_JOINTS.index("Hips")


@dataclass
class LiveFrame:
    """One frame's output of :meth:`LiveEstimator.step`.

    Attributes:
        rows: row name -> ``(21, 3)`` metres (NaN where the modality is unusable this frame), or
            None when the estimator lacks that row (no CNN, no TSP, no fusion layer, no IMU).
        vis_ok, imu_ok: whether this frame's visual / inertial estimate is usable.
        grid: the PVH grid placed this frame (:class:`totalcap.estimator.pvh.Grid`) or None.
        root_source: where the IMU skeleton's root came from this frame.
    """

    rows: dict
    vis_ok: bool
    imu_ok: bool
    grid: object = None
    root_source: str = ""


def _tsp_row(tsp, last_ok: np.ndarray | None, ok: bool, like: np.ndarray) -> np.ndarray:
    """One TSP step ``(J, 3)``: the LSTM is fed the last usable estimate (held over bad frames, as
    the batch path does); the row is NaN while this frame's estimate is unusable or none came yet."""
    if last_ok is None:
        return np.full_like(like, np.nan)
    r = tsp.push(last_ok)
    return r if ok else np.full_like(r, np.nan)


class LiveEstimator:
    """Causal, frame-by-frame :func:`~totalcap.estimator.model.run_sequence` (see the module docstring).

    Args:
        model: a :class:`~totalcap.estimator.model.TotalCaptureModel` (any part may be None: the rows it
            feeds are then None).
        cams: the cameras of the mattes' channels, in order (internal frame), or None for no
            visual branch.
        skeleton: the subject's skeleton (metres), containing the 21 Vicon joints, or None for no
            inertial branch.
        q_ref, q_ib: ``(13, 4)`` w x y z IMU calibration in the internal convention
            (:func:`totalcap.estimator.inertial.bone_rotations`), sensors in ``sensors`` order.
        sensors: the order of the IMU samples' rows (default :data:`totalcap.sim.core.topology.TC_SENSORS`).
        device: where the visual branch computes.
        foot: the subject's :class:`~totalcap.estimator.contact.FootModel`: the floor contact of Fused-DL
            when ``model.config.floor_contact``, and the contact points of the IMU root (None: no floor
            contact, the ankles for the IMU root; :meth:`for_sequence` makes one).
        fps: frames per second (the IMU root's velocities and blend).
        posture: the subject's ``(J, 4)`` posture offsets of the bones without a sensor
            (:func:`totalcap.estimator.inertial.bone_posture`; None: none).
    """

    def __init__(self, model: TotalCaptureModel, cams=None, skeleton: Skeleton | None = None,
                 q_ref: np.ndarray | None = None, q_ib: np.ndarray | None = None, *,
                 sensors: tuple[str, ...] = TC_SENSORS, device: str = "cpu", foot=None, fps: float = 60.0,
                 posture: np.ndarray | None = None):
        from totalcap.estimator.imu_root import LiveRoot
        from totalcap.estimator.pvh import PVHConfig
        from totalcap.estimator.volumetric import VisualEstimator

        self.model = model
        c = model.config
        self.visual = None
        self._need = 0                 # cameras that must see a joint for the visual estimate to count
        if model.cnn is not None and cams:
            cfg = PVHConfig(min_views=c.min_views, drop_worst=c.drop_worst)
            self.visual = VisualEstimator(model.cnn, list(cams), size=c.grid_size, cfg=cfg,
                                          device=device, quantize=True, views=c.cnn_views)
            self._need = cfg.views_needed(len(cams))
        self.sensors = tuple(sensors)
        self.skeleton = skeleton
        self.posture = posture
        self.foot = foot if c.floor_contact else None
        self.root = None               # the IMU root where the cameras have no trustworthy estimate
        if self.visual is not None and c.imu_root != "hold":
            net = model.root_vel if c.imu_root == "auto" else None
            self.root = LiveRoot(fps, net, foot, floor_z=c.floor_z if foot is None else foot.floor_z,
                                 blend=int(round(c.root_blend_s * fps)), fit_steps=bool(c.root_fit))
        self.inertial = skeleton is not None and q_ref is not None and q_ib is not None
        if self.inertial:
            if set(self.sensors) != set(TC_SENSORS):
                raise ModalityUnavailable(f"sensors {self.sensors} are not the 13 TotalCapture sensors")
            self.q_ref = np.asarray(q_ref, float).reshape(len(self.sensors), 4)
            self.q_ib = np.asarray(q_ib, float).reshape(len(self.sensors), 4)
            self._tc_idx = [skeleton.index(n) for n in TC_JOINTS]
            self._foot_idx = [skeleton.index(n) for n in ("LeftFoot", "RightFoot")]
            self._parent_idx = torch.as_tensor(np.maximum(np.asarray(skeleton.parents), 0))
            self._offsets = torch.as_tensor(np.asarray(skeleton.offsets, float))
        self.reset()

    def reset(self) -> None:
        """Forget the past (start of a new recording)."""
        self.tsp_vis = None if self.model.tsp_vis is None else StreamingTSP(self.model.tsp_vis)
        self.tsp_imu = None if self.model.tsp_imu is None else StreamingTSP(self.model.tsp_imu)
        if self.visual is not None:
            self.visual.last_center = self.visual.last_grid = None
        self._last_imu = None if not self.inertial else np.full((len(self.sensors), 4), np.nan)
        self._last_root = None
        self._trusted_root = None      # this frame's visual anchor when its estimate is trusted
        if self.root is not None:
            self.root.reset()
        self._last_vis = None          # last usable visual estimate (for the TSP's hold-fill)
        self._last_imu_pose = None
        self._foot_rot = None          # (2, 3, 3) this frame's foot bone rotations (floor contact)
        fus = self.model.fusion
        self._reliability = None if fus is None or fus.cfg.context <= 0 else \
            Reliability(fus.cfg.joints, fus.cfg.context, fus.cfg.fps)
        self.frames = 0

    # ------------------------------------------------------------------
    def _imu_joints(self, sample: np.ndarray, valid, root: np.ndarray) -> tuple[np.ndarray, bool]:
        """One IMU sample -> ``(21, 3)`` joints at ``root`` and whether any sensor is fresh.

        :func:`totalcap.estimator.inertial.solve_pose` for one frame: the same bone rule
        (:func:`~totalcap.estimator.inertial.global_rotations`) and the project's FK in its torch form
        (:func:`totalcap.sim.core.skeleton.forward_kinematics_torch`, float64), whose per-joint steps cost a
        few microseconds against the numpy form's tens for a single frame."""
        from totalcap.sim.core import conventions as cv
        from totalcap.sim.core.skeleton import forward_kinematics_torch

        from totalcap.estimator.inertial import bone_rotations, global_rotations

        q = np.asarray(sample, float).reshape(len(self.sensors), 4)
        norm = np.linalg.norm(q, axis=-1)
        fresh = np.isfinite(norm) & (norm > 1e-9)
        if valid is not None:
            fresh &= np.asarray(valid, bool).reshape(-1)
        self._last_imu[fresh] = q[fresh] / norm[fresh, None]          # lost: hold the last valid sample
        have = np.isfinite(self._last_imu).all(-1)                      # a sensor never seen yet is absent
        if not have.any():
            return np.full((len(TC_JOINTS), 3), np.nan), False
        bones = bone_rotations(self._last_imu[None], self.q_ref, self.q_ib)[0]
        G = torch.from_numpy(cv.quat_to_mat(global_rotations(
            {SENSOR_BONE[s]: bones[i][None] for i, s in enumerate(self.sensors) if have[i]}, self.skeleton,
            self.model.bones, self.posture)))
        self._foot_rot = G[0, self._foot_idx].numpy()
        L = G[:, self._parent_idx].transpose(-1, -2) @ G                 # local = G_parentᵀ G_child
        L[:, 0] = G[:, 0]
        pos, _ = forward_kinematics_torch(self.skeleton.parents, self._offsets,
                                          torch.as_tensor(root, dtype=torch.float64).reshape(1, 3), L)
        return pos[0, self._tc_idx].numpy(), bool(fresh.any())

    def _in_view(self, vis: np.ndarray, rel: np.ndarray | None) -> bool:
        """Whether this frame's visual estimate ``vis (21, 3)`` counts (run_sequence's tests): its
        joints, and the IMU pose ``rel`` (about its root) placed at its root, in the rig's views."""
        from totalcap.estimator.imu_root import visual_trust

        c = self.model.config
        if c.view_margin is None:
            return True
        if not visual_trust(vis[None], self.visual.cams, self._need, c.view_margin)[0][0]:
            return False                                         # mostly out of the views
        if c.imu_view_fraction is None or rel is None or not np.isfinite(rel).all():
            return True
        return bool(visual_trust((rel + self._anchor(vis, rel))[None], self.visual.cams, self._need, c.view_margin,
                                 fraction=c.imu_view_fraction)[0][0])  # the IMU skeleton cut by the views

    def _anchor(self, vis: np.ndarray, rel: np.ndarray | None) -> np.ndarray:
        """Where the IMU skeleton's root goes on this frame's visual estimate (run_sequence's
        :func:`~totalcap.estimator.imu_root.visual_anchor`); the visual Hips without an IMU pose."""
        from totalcap.estimator.imu_root import visual_anchor

        if rel is None:
            return vis[_HIPS]
        return visual_anchor(vis[None], rel[None], self.model.config.imu_anchor)[0]

    def _visual_rows(self, rows: dict, mattes, rel=None) -> tuple[bool, object]:
        """Fill ``rows['pvh']`` (and ``'pvh_tsp'``) for one frame; ``(vis_ok, grid or None)``; ``rel``:
        this frame's IMU pose about its root, for the view test (None: none)."""
        grid = None
        vis = np.full((len(TC_JOINTS), 3), np.nan)
        if mattes is not None:
            vis = self.visual.step(mattes)
            grid = self.visual.last_grid
        vis_ok = bool(np.isfinite(vis).all())
        if vis_ok and not self._in_view(vis, rel):               # as no hull (run_sequence)
            vis, vis_ok = np.full_like(vis, np.nan), False
        rows["pvh"] = vis
        self._trusted_root = self._anchor(vis, rel) if vis_ok else None
        if vis_ok:
            self._last_vis = vis
            self._last_root = self._trusted_root
        if self.tsp_vis is not None:
            rows["pvh_tsp"] = _tsp_row(self.tsp_vis, self._last_vis, vis_ok, vis)
        return vis_ok, grid

    def _inertial_rows(self, rows: dict, rel, fresh: bool, root) -> tuple[bool, str]:
        """Fill ``rows['imu']`` (and ``'imu_tsp'``) for one frame from its IMU pose ``rel`` about its
        root (``fresh``: some sensor sent a sample); ``(imu_ok, root source)``. The root is ``root``
        when given, else the visual or the IMU root (:class:`~totalcap.estimator.imu_root.LiveRoot`), else
        the origin when there is no visual branch; with a visual branch but no hull yet the row is NaN."""
        imu_ok = False
        if root is not None:
            rp, src = np.asarray(root, float).reshape(3), "given"
        elif self.root is not None:
            rp = self.root.step(rel, self._foot_rot, self._trusted_root)
            src = "visual branch (PVH)" if self._trusted_root is not None else \
                ("none yet (no visual hull so far)" if rp is None else "IMUs (no trustworthy visual estimate)")
        elif self._last_root is not None:
            rp, src = self._last_root, "visual branch (PVH)"
        elif self.visual is None:
            rp, src = np.zeros(3), "origin (no visual branch)"
        else:
            rp, src = None, "none yet (no visual hull so far)"
        if rp is None:
            ij = np.full((len(TC_JOINTS), 3), np.nan)
        else:
            ij = rel + rp
            imu_ok = fresh and bool(np.isfinite(ij).all())
            if not imu_ok:
                ij = np.full_like(ij, np.nan)
        rows["imu"] = ij
        if imu_ok:
            self._last_imu_pose = ij
        if self.tsp_imu is not None:
            rows["imu_tsp"] = _tsp_row(self.tsp_imu, self._last_imu_pose, imu_ok, ij)
        return imu_ok, src

    def _fused_rows(self, rows: dict, vis_ok: bool, imu_ok: bool) -> None:
        """Fill ``rows['fused_mean']`` and ``'fused_dl'`` (floor contact applied) from the TSP rows."""
        v, i = rows["pvh_tsp"][None], rows["imu_tsp"][None]
        vo, io = np.array([vis_ok]), np.array([imu_ok])
        rows["fused_mean"] = fuse_mean(v, i, vo, io)[0]
        if self.model.fusion is not None:
            ctx = None if self._reliability is None else self._reliability.step(v[0], i[0], vis_ok, imu_ok)[None]
            rows["fused_dl"] = apply_fusion(self.model.fusion, v, i, vo, io, ctx=ctx)[0]
            if self.foot is not None and imu_ok and self._foot_rot is not None:
                from totalcap.estimator.contact import apply_floor_contact

                rows["fused_dl"] = apply_floor_contact(rows["fused_dl"][None], self._foot_rot[None], self.foot)[0]

    @torch.inference_mode()
    def step(self, mattes=None, imu: np.ndarray | None = None, valid: np.ndarray | None = None,
             root: np.ndarray | None = None) -> LiveFrame:
        """Process one frame.

        Args:
            mattes: ``(C, H, W)`` uint8 (0..255) or float (0..1) foreground probability of the
                cameras ``cams`` in order, or None (no video this frame).
            imu: ``(13, 4)`` w x y z IMU orientations (sensor -> Xsens global) in ``sensors``
                order, or None (no IMU packet this frame: every sensor holds).
            valid: optional ``(13,)`` bool packet flags (False = lost; a non-finite or zero
                quaternion is lost too).
            root: optional ``(3,)`` metres, an external root (Hips) position for the IMU skeleton,
                overriding the visual root.

        Returns:
            :class:`LiveFrame` (rows as in :func:`~totalcap.estimator.model.run_sequence`).
        """
        rows: dict = {k: None for k in ROW_NAMES}
        grid = None
        vis_ok = imu_ok = False
        src = ""
        rel = fresh = None
        if self.inertial:            # the IMU pose about its root (the view test needs it)
            sample = np.full((len(self.sensors), 4), np.nan) if imu is None else imu
            rel, fresh = self._imu_joints(sample, valid, np.zeros(3))
        if self.visual is not None:
            vis_ok, grid = self._visual_rows(rows, mattes, rel if root is None and self.inertial else None)
        if self.inertial:
            imu_ok, src = self._inertial_rows(rows, rel, fresh, root)
        if rows["pvh_tsp"] is not None and rows["imu_tsp"] is not None:
            self._fused_rows(rows, vis_ok, imu_ok)
        self.frames += 1
        return LiveFrame(rows, vis_ok, imu_ok, grid, src)

    # ------------------------------------------------------------------
    @classmethod
    def for_sequence(cls, model: TotalCaptureModel, seq, cameras=None, device: str = "cpu") -> "LiveEstimator":
        """Set up for a dataset :class:`~totalcap.sim.formats.totalcapture.Sequence` as
        :func:`~totalcap.estimator.model.run_sequence` would: the cameras with a matte video (``cameras``:
        names to keep), the IMU calibration of ``model.config.calibration`` (files, or estimated
        from the calibration pose at the start) and the subject's skeleton (ground truth of the
        calibration frames, the BVH, or the default). The calibration step may look at the whole
        recording (the knee-hinge heading); the frames are then processed causally."""
        import warnings

        from totalcap.estimator.inertial import _subject_skeleton, estimate_sequence

        cams = [c for c in (seq.cameras or []) if c.name in seq.matte_paths
                and (cameras is None or c.name in set(cameras))] if seq.matte_paths else []
        skel = q_ref = q_ib = foot = posture = None
        if seq.imu is not None:
            c = model.config
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = estimate_sequence(seq, root=None, calibration=c.calibration, calib_seconds=c.calib_seconds,
                                        bones=model.bones, bone_posture=c.bone_posture)
            posture = res.posture
            fps = float(getattr(seq, "fps", 60.0) or 60.0)
            calib = slice(0, max(1, int(round(c.calib_seconds * fps))))
            skel, _ = _subject_skeleton(seq, calib, "auto", 1.75)
            q_ref, q_ib = res.q_ref, res.q_ib
            from totalcap.estimator.contact import foot_model

            try:
                foot = foot_model(skel, None if seq.gt_pos is None else np.asarray(seq.gt_pos, float)[calib],
                                  floor_z=c.floor_z)
            except ValueError:                   # no forward direction: the IMU root uses the ankles alone
                if c.floor_contact:
                    raise
        fps = float(getattr(seq, "fps", 60.0) or 60.0)
        return cls(model, cams or None, skel, q_ref, q_ib, device=device, foot=foot, fps=fps, posture=posture)


def run_live(model: TotalCaptureModel, seq, *, cameras=None, device: str = "cpu",
             latency: list | None = None) -> SequenceOutput:
    """Stream a whole dataset sequence through :class:`LiveEstimator` frame by frame and collect
    the rows like :func:`~totalcap.estimator.model.run_sequence` (``rows[name] (T, 21, 3)`` metres).
    ``latency``: a list that gets, per frame, the seconds :meth:`LiveEstimator.step` took (from the
    frame's decoded mattes and IMU sample to every row)."""
    import time

    from totalcap.sim.formats.totalcapture import iter_mattes

    live = LiveEstimator.for_sequence(model, seq, cameras, device)
    T = seq.num_frames
    mattes = iter_mattes(seq, cams=[c.name for c in live.visual.cams]) if live.visual is not None else None
    q = valid = None
    if live.inertial:
        imu = seq.imu
        order = [imu.names.index(s) for s in live.sensors]
        q = np.asarray(imu.quat, float)[:, order]
        if imu.valid is not None:
            # as estimate_sequence: a finite quaternion lacking another channel (an export without
            # gyro/mag) is a usable orientation sample, not a lost one
            others = [np.isfinite(np.asarray(x)).all(-1) for x in (imu.acc, imu.gyro, imu.mag) if x is not None]
            partial = np.isfinite(imu.quat).all(-1) & ~np.all(others, axis=0) if others else False
            valid = (np.asarray(imu.valid, bool) | partial)[:, order]
    frames = []
    for t in range(T):
        m = next(mattes) if mattes is not None else None
        t0 = time.perf_counter()
        frames.append(live.step(m, None if q is None else q[t], None if valid is None else valid[t]))
        if latency is not None:
            latency.append(time.perf_counter() - t0)
    rows = {k: (None if not frames or frames[0].rows[k] is None else np.stack([f.rows[k] for f in frames]))
            for k in ROW_NAMES}
    vis_ok = np.array([f.vis_ok for f in frames]) if live.visual is not None else None
    imu_ok = np.array([f.imu_ok for f in frames]) if live.inertial else None
    gt = None if seq.gt_pos is None else np.asarray(seq.gt_pos, float)[:T]
    return SequenceOutput(f"{seq.subject}/{seq.seq}", rows, vis_ok, imu_ok, gt, {"mode": "live"})


__all__ = ["LiveEstimator", "LiveFrame", "run_live"]
