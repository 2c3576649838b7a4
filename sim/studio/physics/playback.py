"""The physics playback: :class:`PhysicsPlayback` streams a motion through the MuJoCo simulation
of the humanoid on the floor (see :mod:`totalcap.sim.studio.physics`), :class:`PhysicsLog` keeps its
per-frame records, :func:`physics_report` summarises a whole run."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import mujoco
import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.motion import Motion
from totalcap.sim.studio.humanoid import Humanoid
from totalcap.sim.studio.physics.config import PhysicsConfig, PhysicsTrackingError
from totalcap.sim.studio.physics.controller import ContactController
from totalcap.sim.studio.physics.landings import CONTACT_HEIGHT_M, landing_windows, reference_landings, touchdowns
from totalcap.sim.studio.physics.reference import prepare_reference
from totalcap.sim.studio.playback import foot_points, foot_skate, geom_lowest_z, ground_penetration, kinematic_trajectory


@dataclass
class PhysicsLog:
    """Per-frame records of a physics playback (all lists of length T once done).

    Attributes:
        residual_force_n, residual_torque_nm: magnitude of the applied root residual
            force (N) and torque (N m), mean over the frame's substeps.
        requested_force_n: magnitude of the residual force the controller asked for
            before the cap, N.
        root_height_error_m: simulated − reference root height, m.
        joint_error_m: mean joint position error against the reference, m.
        penetration_m: deepest body point below the floor, m.
        foot_points: ``(4, 3)`` heel/toe sole points per frame (:func:`totalcap.sim.studio.playback.foot_points`), m.
        foot_contact: ``(2,)`` bool per frame: the left, right foot touches the floor.
        reference_foot_low_m: ``(2,)`` per frame: the lowest point of the left, right foot in
            the pose of the reference tracked (re-grounded, feet planted, heels cleared), m
            above the floor (:func:`reference_landings`).
        qpos: ``(nq,)`` simulated MuJoCo ``qpos`` per frame (:meth:`PhysicsPlayback.simulated_motion`).
        reference_shift_m: the constant vertical shift applied to the reference, m.
        heel_lift_frames, heel_lift_max_deg: frames of the reference whose feet
            :func:`clear_gliding_heels` pitched, and the largest angle, degrees.
        plant_root_max_mm, plant_foot_max_mm: the largest vertical shift
            :func:`plant_stance_feet` gave the reference's root and a stance foot, mm.
    """

    residual_force_n: list = field(default_factory=list)
    residual_torque_nm: list = field(default_factory=list)
    requested_force_n: list = field(default_factory=list)
    root_height_error_m: list = field(default_factory=list)
    joint_error_m: list = field(default_factory=list)
    penetration_m: list = field(default_factory=list)
    foot_points: list = field(default_factory=list)
    foot_contact: list = field(default_factory=list)
    reference_foot_low_m: list = field(default_factory=list)
    qpos: list = field(default_factory=list)
    reference_shift_m: float = 0.0
    heel_lift_frames: int = 0
    heel_lift_max_deg: float = 0.0
    plant_root_max_mm: float = 0.0
    plant_foot_max_mm: float = 0.0

    def summary(self, fps: float, fall_height_m: float = 0.10) -> dict:
        """The keys ``inspect --physics`` reports (mm and N): ``tracking_error_mm`` (mean),
        ``tracking_error_max_mm`` (worst frame), ``fell``, ``foot_skate_mm``,
        ``ground_penetration_max_mm``, ``residual_force_mean_n``, ``residual_force_max_n``,
        ``residual_torque_mean_nm``, ``reference_shift_mm``, ``heel_lift_frames``,
        ``heel_lift_max_deg``, ``plant_root_max_mm``, ``plant_foot_max_mm``, ``landings`` (the
        reference's, :func:`reference_landings`, both feet), ``extra_touchdowns`` (simulated foot
        touchdowns, :func:`touchdowns`, outside every landing's window, :func:`landing_windows`: a
        foot bouncing, or brushing the floor while the reference's stays above it),
        ``airborne_frames`` (neither simulated foot touches the floor), ``frames``.

        ``foot_skate_mm`` is :func:`totalcap.sim.studio.playback.foot_skate` with a heel/toe point in contact
        when its foot touches the floor in the simulation and the point is within
        :data:`CONTACT_HEIGHT_M` of it (and slow vertically): the horizontal slide of stance
        points. The kinematic heuristic (3 cm, no contact flags) also counts a swing toe or
        heel passing 0.5–3 cm over the floor: 18 mm of "skate" on a procedural walk whose
        stance feet do not move at all, and 20 cm phases of a swing heel skimming the floor
        at 3–4 m/s on the CMU walk."""
        fp = np.array(self.foot_points) if self.foot_points else np.zeros((0, 4, 3))
        touch = np.repeat(np.array(self.foot_contact, bool).reshape(-1, 2), 2, axis=1)   # FOOT_POINTS order
        def mean(x):
            return float(np.mean(x)) if len(x) else 0.0
        return {
            "tracking_error_mm": mean(self.joint_error_m) * 1000.0,
            "tracking_error_max_mm": float(np.max(self.joint_error_m, initial=0.0) * 1000.0),
            "fell": bool(np.max(np.abs(self.root_height_error_m), initial=0.0) > fall_height_m),
            "foot_skate_mm": float(foot_skate(fp, fps, height_tol=CONTACT_HEIGHT_M, touching=touch))
                             if len(fp) >= 2 else 0.0,
            "ground_penetration_max_mm": float(np.max(self.penetration_m, initial=0.0) * 1000.0),
            "residual_force_mean_n": mean(self.residual_force_n),
            "residual_force_max_n": float(np.max(self.residual_force_n, initial=0.0)),
            "residual_torque_mean_nm": mean(self.residual_torque_nm),
            "reference_shift_mm": float(self.reference_shift_m * 1000.0),
            "heel_lift_frames": int(self.heel_lift_frames),
            "heel_lift_max_deg": float(self.heel_lift_max_deg),
            "plant_root_max_mm": float(self.plant_root_max_mm),
            "plant_foot_max_mm": float(self.plant_foot_max_mm),
            **self._landing_counts(),
            "frames": len(self.joint_error_m),
        }

    def landing_windows(self) -> list[list[tuple[int, int]]]:
        """Per foot (left, right), the :func:`landing_windows` of the reference's landings."""
        low = np.array(self.reference_foot_low_m, float).reshape(-1, 2)
        c = np.array(self.foot_contact, bool).reshape(-1, 2)
        return [landing_windows(reference_landings(low[:, f]), c[:, f]) for f in (0, 1)]

    def _landing_counts(self) -> dict:
        c = np.array(self.foot_contact, bool).reshape(-1, 2)
        wins = self.landing_windows()
        extra = sum(int(not any(a <= i < b for a, b in wins[f])) for f in (0, 1) for i in touchdowns(c[:, f]))
        return {"landings": sum(len(w) for w in wins), "extra_touchdowns": extra,
                "airborne_frames": int(np.count_nonzero(~c.any(axis=1)))}

    def per_frame(self) -> dict:
        """Per-frame residuals for a manifest: ``{'residual_force_n': [...], 'residual_torque_nm': [...]}``
        (rounded to 0.01)."""
        return {"residual_force_n": [round(float(x), 2) for x in self.residual_force_n],
                "residual_torque_nm": [round(float(x), 2) for x in self.residual_torque_nm]}


class PhysicsPlayback:
    """Stream a motion through the physics simulation; iterate for ``(i, data)``.

    ``data`` is a separate ``MjData`` holding the simulated state at frame ``i``'s
    time (``time = i / fps``) with ``mj_forward`` evaluated there and the
    accelerometers averaged (see the module docstring); it is reused every frame,
    copy what you keep. ``log`` holds the per-frame residuals and tracking errors.
    The same ``(i, data)`` protocol as :func:`totalcap.sim.studio.playback.iter_playback`.

    The humanoid's model is changed in place (timestep, contact and friction
    parameters, dense Jacobians, no joint limits): give the physics playback its own
    :class:`~totalcap.sim.studio.humanoid.Humanoid` (``compile_humanoid`` again).
    """

    def __init__(self, humanoid: Humanoid, motion: Motion, cfg: PhysicsConfig | None = None,
                 record_substeps: bool = False):
        self.h = humanoid
        self.motion = motion
        self.cfg = cfg = cfg or PhysicsConfig()
        self.log = PhysicsLog()
        self.record_substeps = record_substeps
        self._substep_acc: list[np.ndarray] = []
        m = humanoid.model
        self.fps = float(motion.fps)
        self.substeps = cfg.substeps or max(1, int(np.ceil(1.0 / (self.fps * cfg.max_timestep) - 1e-9)))
        dt = 1.0 / (self.fps * self.substeps)
        _configure_model(m, cfg, dt)
        self.control_every = max(1, int(np.floor(cfg.max_control_timestep / dt + 1e-9)))
        self.qpos_ref, self.qvel_ref, self.qacc_ref = kinematic_trajectory(humanoid, motion)
        derivatives = prepare_reference(humanoid, self.qpos_ref, self.fps, cfg, self.log)
        if derivatives is not None:
            self.qvel_ref, self.qacc_ref = derivatives
        acc_keys = [k for k in humanoid.sensor_adr if k[1] == "acc"]
        self.acc_adr = np.concatenate([np.arange(m.nsensordata)[humanoid.sensor_adr[k]] for k in acc_keys])
        self._acc_sensor = [k[0] for k in acc_keys]     # sensor of each 3 columns of acc_adr
        self.controller = ContactController(humanoid, cfg)
        self.weight = self.controller.weight
        self._foot_geoms = [{g for g in humanoid.body_geom_ids if int(m.geom_bodyid[g]) == humanoid.body_ids[f]}
                            for f in ("LeftFoot", "RightFoot")]
        self._foot_geom_list = [sorted(g) for g in self._foot_geoms]

    def _reference(self, i: int, alpha: float):
        """Reference (qpos, qvel, qacc) at time (i + alpha) / fps."""
        m = self.h.model
        T = len(self.qpos_ref)
        j = min(i + 1, T - 1)
        q = self.qpos_ref[i].copy()
        if alpha > 0 and j != i:
            v = np.zeros(m.nv)
            mujoco.mj_differentiatePos(m, v, 1.0 / self.fps, self.qpos_ref[i], self.qpos_ref[j])
            mujoco.mj_integratePos(m, q, v, alpha / self.fps)
        qv = (1 - alpha) * self.qvel_ref[i] + alpha * self.qvel_ref[j]
        qa = (1 - alpha) * self.qacc_ref[i] + alpha * self.qacc_ref[j]
        return q, qv, qa

    def simulated_motion(self) -> Motion:
        """The simulated body as a :class:`~totalcap.sim.core.motion.Motion` on the reference's skeleton (root
        position and local joint rotations of the frames played so far, same fps; end sites and
        joints the humanoid lacks keep the reference's rotations): the ground truth of physics
        mode, e.g. for the dataset's BVH."""
        mo = self.motion
        T = len(self.log.qpos)
        q = np.array(self.log.qpos).reshape(T, -1)
        m = self.h.model
        local = mo.local_quat[:T].copy()
        root = q[:, :3].copy()
        for name in self.h.joint_names:
            j = m.joint("root" if self.h.skeleton.parents[self.h.skeleton.index(name)] < 0 else name)
            a = int(m.jnt_qposadr[j.id]) + (3 if j.type == mujoco.mjtJoint.mjJNT_FREE else 0)
            local[:, mo.skeleton.index(name)] = cv.quat_fix_sign(cv.quat_normalize(q[:, a:a + 4]))
        meta = dict(mo.meta, physics={"reference_shift_m": self.log.reference_shift_m})
        return Motion(mo.skeleton, root, local, mo.fps, name=mo.name, meta=meta)

    def substep_accelerometers(self, sensors) -> tuple[float, np.ndarray]:
        """The accelerometer readings of every physics substep played so far (a playback made
        with ``record_substeps=True``): ``(t0, acc (N, S, 3))``, the clean specific force (m/s²,
        gravity included, sensor frame) of ``sensors`` (S names of :data:`totalcap.sim.core.topology.TC_SENSORS`)
        at the end of each substep; substep ``j`` spans ``t0 + [j, j + 1] · dt`` seconds from
        the first frame (``dt = 1 / (fps · substeps)``; ``t0 < 0``: each frame's window is
        centred on its time). The mean over the ``k = substeps`` substeps of frame ``i``'s
        window, ``acc[i k:(i + 1) k].mean(0)`` (``strapdown`` of ``benchmarks/heel_strike.py``), is that frame's reading."""
        if not self.record_substeps:
            raise ValueError("substep_accelerometers needs a playback made with record_substeps=True")
        for s in sensors:
            if s not in self._acc_sensor:
                raise ValueError(f"unknown sensor {s!r}; the humanoid's accelerometers: {self._acc_sensor}")
        cols = np.array([3 * self._acc_sensor.index(s) + np.arange(3) for s in sensors], int).reshape(-1)
        a = np.array(self._substep_acc, float).reshape(len(self._substep_acc), -1)
        k = self.substeps
        return -(k - k // 2) / (self.fps * k), a[:, cols].reshape(len(a), -1, 3)

    # -- streaming ---------------------------------------------------------------
    def __iter__(self) -> Iterator[tuple[int, mujoco.MjData]]:
        m = self.h.model
        T = len(self.qpos_ref)
        if T == 0:
            return
        d = mujoco.MjData(m)
        out = mujoco.MjData(m)
        ref = mujoco.MjData(m)
        d.qpos[:] = self.qpos_ref[0]
        d.qvel[:] = self.qvel_ref[0]
        k = self.substeps
        half = k // 2
        step = _Stepper(self, d)
        for _ in range(k - half):           # warm-up: the half window before frame 0
            step(0, 0)
        for i in range(T):
            out.qpos[:] = d.qpos
            out.qvel[:] = d.qvel
            out.qfrc_applied[:] = d.qfrc_applied
            out.time = i / self.fps
            for s in range(half):
                step(i, s)
            mujoco.mj_forward(m, out)
            out.sensordata[self.acc_adr], wrench = step.take()
            self._record(i, out, ref, wrench)
            yield i, out
            for s in range(half, k):
                step(i, s)

    def _record(self, i: int, out: mujoco.MjData, ref: mujoco.MjData, wrench: np.ndarray) -> None:
        """Log frame ``i`` (the simulated state ``out``; ``wrench``: mean |residual force|,
        |residual torque|, |requested force| over its substeps) against the reference (posed in
        ``ref``); raise :class:`PhysicsTrackingError` where the body fell or lost the reference."""
        m = self.h.model
        cfg = self.cfg
        bids = [self.h.body_ids[n] for n in self.h.joint_names]
        root = bids[0]
        fres, tres, req = wrench
        self.log.residual_force_n.append(float(fres))
        self.log.residual_torque_nm.append(float(tres))
        self.log.requested_force_n.append(float(req))
        ref.qpos[:] = self.qpos_ref[i]
        mujoco.mj_kinematics(m, ref)
        self.log.reference_foot_low_m.append(
            [float(np.min(geom_lowest_z(m, ref, self._foot_geom_list[f]))) for f in (0, 1)])
        self.log.joint_error_m.append(float(np.linalg.norm(out.xpos[bids] - ref.xpos[bids], axis=1).mean()))
        dz = float(out.xpos[root, 2] - ref.xpos[root, 2])
        self.log.root_height_error_m.append(dz)
        self.log.penetration_m.append(ground_penetration(self.h, out) / 1000.0)
        self.log.foot_points.append(foot_points(self.h, out))
        touching = {int(g) for g in np.asarray(out.contact.geom[:out.ncon]).ravel()}
        self.log.foot_contact.append([bool(touching & f) for f in self._foot_geoms])
        self.log.qpos.append(out.qpos.copy())
        dist = float(np.linalg.norm(out.xpos[root] - ref.xpos[root]))
        cos_half = abs(float(np.dot(out.xquat[root], ref.xquat[root])))
        if abs(dz) > cfg.fall_height_m or dist > 3 * cfg.fall_height_m \
                or cos_half < np.cos(np.deg2rad(cfg.max_root_angle_deg) / 2.0):
            ang = np.rad2deg(2 * np.arccos(min(cos_half, 1.0)))
            raise PhysicsTrackingError(
                f"motion {self.motion.name!r}: the simulated body fell or lost the reference at frame {i} "
                f"(t = {i / self.fps:.2f} s: root {dz * 100:+.1f} cm from the reference height, "
                f"{dist * 100:.1f} cm from the reference position, orientation {ang:.0f} deg off); "
                "the motion is not physically trackable (a flying root, acrobatics, or a reference "
                "the floor cannot support); use kinematic playback")


def _configure_model(m: mujoco.MjModel, cfg: PhysicsConfig, dt: float) -> None:
    """Set ``m`` up for the physics playback (in place): timestep ``dt`` s, dense Jacobians, the
    elliptic cone with ``impratio``, no joint limits, and the contacts' friction, condim and
    ``solref`` from ``cfg``."""
    m.opt.timestep = dt
    m.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
    m.opt.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    m.opt.impratio = cfg.impratio
    m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
    m.geom_friction[:, 0] = cfg.friction
    if cfg.torsional_friction > 0:
        m.geom_condim[:] = 4
        m.geom_friction[:, 1] = cfg.torsional_friction
    m.geom_solref[:, 0] = max(cfg.contact_timeconst, 2.0 * dt)
    m.geom_solref[:, 1] = 1.0


class _Stepper:
    """One physics substep of a :class:`PhysicsPlayback` per call ``(i, s)`` (substep ``s`` of
    frame ``i``): the controller runs every ``control_every`` substeps, its output held in
    between; the accelerometers and the applied wrench are summed until :meth:`take`."""

    def __init__(self, pb: "PhysicsPlayback", d: mujoco.MjData):
        self.pb, self.d = pb, d
        self.acc = np.zeros(len(pb.acc_adr))
        self.wrench = np.zeros(3)            # sums of |force|, |torque|, |requested force|
        self.n_sub = 0
        self.n_step, self.tau, self.req = 0, None, 0.0

    def __call__(self, i: int, s: int) -> None:
        pb, d = self.pb, self.d
        m = pb.h.model
        T = len(pb.qpos_ref)
        mujoco.mj_step1(m, d)
        if self.n_step % pb.control_every == 0:
            q, v, a = pb._reference(i, s / pb.substeps) if i < T - 1 else pb._reference(i, 0.0)
            self.tau, self.req = pb.controller(d, q, v, a)
        self.n_step += 1
        d.qfrc_applied[:] = self.tau
        mujoco.mj_step2(m, d)
        self.acc[:] += d.sensordata[pb.acc_adr]
        if pb.record_substeps:
            pb._substep_acc.append(d.sensordata[pb.acc_adr].copy())
        self.wrench[:] += (np.linalg.norm(self.tau[:3]), np.linalg.norm(self.tau[3:6]), self.req)
        self.n_sub += 1

    def take(self) -> tuple[np.ndarray, np.ndarray]:
        """``(acc, wrench)``: the means over the substeps since the last call, then reset."""
        n = max(self.n_sub, 1)
        out = self.acc / n, self.wrench / n
        self.acc[:] = 0.0
        self.wrench[:] = 0.0
        self.n_sub = 0
        return out


def physics_report(humanoid: Humanoid, motion: Motion, cfg: PhysicsConfig | None = None) -> dict:
    """Run the physics playback through and summarise it (keys of :meth:`PhysicsLog.summary`).

    A motion that cannot be tracked returns the summary up to the failure with
    ``error`` (the message) and ``fell = True``.
    """
    pb = PhysicsPlayback(humanoid, motion, cfg)
    try:
        for _ in pb:
            pass
    except PhysicsTrackingError as e:
        out = pb.log.summary(motion.fps, pb.cfg.fall_height_m)
        out.update(error=str(e), fell=True)
        return out
    return pb.log.summary(motion.fps, pb.cfg.fall_height_m)
