"""Kinematic playback of a motion on the humanoid, and playback-quality measures.

Conventions (:mod:`totalcap.sim.core.conventions`): metres, seconds, radians, Z-up world,
quaternions w x y z. MuJoCo's ``qpos`` of the humanoid is the free joint 'root'
(world position of the Hips joint, then its world rotation w x y z) followed by one
ball joint quaternion (the local rotation, w x y z) per non-root body; ``qvel`` is
the root's linear velocity (world frame), its angular velocity (Hips frame) and
each ball joint's angular velocity in its child body frame (rad/s).

Why ``mj_inverse``: MuJoCo's accelerometer and gyro read the body accelerations
computed from ``qacc``. With ``qpos`` alone ``mj_forward`` integrates nothing and
reads an unactuated body in free fall (accelerometer ≈ 0). :func:`iter_playback`
sets ``qpos``, ``qvel`` and the finite-difference ``qacc`` and calls
``mj_inverse``, so the sensors read the prescribed motion (gravity included).
"""
from __future__ import annotations

from typing import Iterator

import mujoco
import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.humanoid import Humanoid
from totalcap.sim.core.motion import Motion


def _joint_qpos_adr(humanoid: Humanoid) -> dict[str, int]:
    m = humanoid.model
    out = {}
    for name in humanoid.joint_names:
        jname = "root" if humanoid.skeleton.parents[humanoid.skeleton.index(name)] < 0 else name
        out[name] = int(m.jnt_qposadr[m.joint(jname).id])
    return out


def motion_to_qpos(humanoid: Humanoid, motion: Motion) -> np.ndarray:
    """MuJoCo ``qpos (T, nq)`` of ``motion``.

    ``motion.skeleton`` must name every body joint of ``humanoid.skeleton``; other joints
    (end sites, extra source joints) are ignored. Only the root translation and the
    local rotations are used: bone lengths are the humanoid's, so give a motion on
    ``humanoid.skeleton`` (e.g. from :func:`totalcap.sim.studio.retarget.prepare_motion`) for the joint
    positions to match the motion's own forward kinematics. Quaternion signs are
    made continuous in time.
    """
    missing = [n for n in humanoid.joint_names if n not in motion.skeleton.names]
    if missing:
        raise ValueError(f"motion {motion.name!r} lacks the humanoid joints {missing}")
    T = motion.num_frames
    qpos = np.tile(humanoid.model.qpos0, (T, 1))
    root = humanoid.skeleton.names[0]
    for name, adr in _joint_qpos_adr(humanoid).items():
        q = cv.quat_fix_sign(cv.quat_normalize(motion.local_quat[:, motion.skeleton.index(name)]))
        if name == root:
            qpos[:, adr:adr + 3] = motion.root_pos
            qpos[:, adr + 3:adr + 7] = q
        else:
            qpos[:, adr:adr + 4] = q
    return qpos


def differentiate_qpos(model: mujoco.MjModel, qpos: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``qvel (T, nv)`` and ``qacc (T, nv)`` of a trajectory ``qpos (T, nq)`` sampled every ``dt`` s.

    Uses ``mj_differentiatePos`` (quaternions on the manifold). ``qvel``: central
    differences inside, second-order one-sided at the ends. ``qacc``: the difference
    of the neighbouring half-step velocities inside (the three-point second
    derivative), the neighbouring value at the ends. T = 1 gives zeros.
    """
    qpos = np.asarray(qpos, float)
    T = qpos.shape[0]
    nv = model.nv
    qvel = np.zeros((T, nv))
    qacc = np.zeros((T, nv))
    if T < 2:
        return qvel, qacc
    half = np.zeros((T - 1, nv))       # velocity between frames i and i+1
    for i in range(T - 1):
        mujoco.mj_differentiatePos(model, half[i], dt, qpos[i], qpos[i + 1])
    if T == 2:
        qvel[:] = half[0]
        return qvel, qacc
    for i in range(1, T - 1):
        mujoco.mj_differentiatePos(model, qvel[i], 2.0 * dt, qpos[i - 1], qpos[i + 1])
    v02 = np.zeros(nv)
    mujoco.mj_differentiatePos(model, v02, 2.0 * dt, qpos[0], qpos[2])
    qvel[0] = 2.0 * half[0] - v02
    mujoco.mj_differentiatePos(model, v02, 2.0 * dt, qpos[T - 3], qpos[T - 1])
    qvel[T - 1] = 2.0 * half[T - 2] - v02
    qacc[1:T - 1] = (half[1:] - half[:-1]) / dt
    qacc[0] = qacc[1]
    qacc[T - 1] = qacc[T - 2]
    return qvel, qacc


def kinematic_trajectory(humanoid: Humanoid, motion: Motion) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(qpos (T, nq), qvel (T, nv), qacc (T, nv))`` of ``motion`` on ``humanoid``
    (:func:`motion_to_qpos` then :func:`differentiate_qpos` at ``1 / motion.fps``)."""
    qpos = motion_to_qpos(humanoid, motion)
    qvel, qacc = differentiate_qpos(humanoid.model, qpos, 1.0 / motion.fps)
    return qpos, qvel, qacc


def iter_playback(humanoid: Humanoid, motion: Motion, data: mujoco.MjData | None = None
                  ) -> Iterator[tuple[int, mujoco.MjData]]:
    """Stream the motion: for each frame ``i`` set ``qpos``, ``qvel``, ``qacc`` and
    ``time = i / fps``, call ``mj_inverse`` (positions, velocities, accelerations and
    all sensors), and yield ``(i, data)``. The same ``data`` is reused every frame:
    copy what you keep."""
    data = mujoco.MjData(humanoid.model) if data is None else data
    qpos, qvel, qacc = kinematic_trajectory(humanoid, motion)
    for i in range(qpos.shape[0]):
        data.time = i / motion.fps
        data.qpos[:] = qpos[i]
        data.qvel[:] = qvel[i]
        data.qacc[:] = qacc[i]
        mujoco.mj_inverse(humanoid.model, data)
        yield i, data


# ---------------------------------------------------------------------------
# Playback quality
# ---------------------------------------------------------------------------
def body_positions(humanoid: Humanoid, data: mujoco.MjData, names=None) -> np.ndarray:
    """``(J, 3)`` world positions (metres) of the bodies ``names`` (default
    ``humanoid.joint_names``) = MuJoCo's ``xpos``: the joint positions."""
    names = humanoid.joint_names if names is None else names
    return np.array([data.xpos[humanoid.body_ids[n]] for n in names])


def geom_lowest_z(model: mujoco.MjModel, data: mujoco.MjData, geom_ids) -> np.ndarray:
    """Lowest world z (metres) of each geom in ``geom_ids`` from its pose and size
    (sphere, capsule, ellipsoid, box, cylinder, mesh vertices; other types use their
    bounding sphere)."""
    out = np.empty(len(geom_ids))
    G = mujoco.mjtGeom
    for k, g in enumerate(geom_ids):
        c = data.geom_xpos[g]
        Rz = data.geom_xmat[g].reshape(3, 3)[2]   # world z of each geom axis
        s = model.geom_size[g]
        t = model.geom_type[g]
        if t == G.mjGEOM_SPHERE:
            low = c[2] - s[0]
        elif t == G.mjGEOM_CAPSULE:
            low = c[2] - abs(Rz[2]) * s[1] - s[0]
        elif t == G.mjGEOM_CYLINDER:
            low = c[2] - abs(Rz[2]) * s[1] - s[0] * np.hypot(Rz[0], Rz[1])
        elif t == G.mjGEOM_ELLIPSOID:
            low = c[2] - np.sqrt(np.sum((Rz * s) ** 2))
        elif t == G.mjGEOM_BOX:
            low = c[2] - np.sum(np.abs(Rz) * s)
        elif t == G.mjGEOM_MESH:
            m = model.geom_dataid[g]
            a = model.mesh_vertadr[m]
            low = c[2] + (model.mesh_vert[a:a + model.mesh_vertnum[m]] @ Rz).min()
        else:
            low = c[2] - model.geom_rbound[g]
        out[k] = low
    return out


def ground_penetration(humanoid: Humanoid, data: mujoco.MjData) -> float:
    """How far (mm, >= 0) the lowest body geom point lies below the floor z = 0."""
    z = geom_lowest_z(humanoid.model, data, humanoid.body_geom_ids)
    return float(max(0.0, -z.min()) * 1000.0)


FOOT_POINTS = ("LeftFoot_heel", "LeftFoot_toe", "RightFoot_heel", "RightFoot_toe")
"""The sole sites of :func:`foot_points`, in order."""


def foot_points(humanoid: Humanoid, data: mujoco.MjData) -> np.ndarray:
    """``(4, 3)`` world positions (metres) of the heel and toe sole sites of each foot,
    in the order of :data:`FOOT_POINTS`."""
    m = humanoid.model
    return np.array([data.site_xpos[m.site(n).id] for n in FOOT_POINTS])


STANCE_GLIDE_SPEED_MS = 1.0
"""A foot point moving horizontally faster than this (m/s) is passing, not standing: real heels
touch down at well under 1 m/s (:func:`foot_contact`)."""
CONTACT_HEIGHT_M = 0.03
"""A foot point below this height (m), slow (:data:`STANCE_GLIDE_SPEED_MS`, vertically
0.15 m/s), stands on the floor (:func:`foot_contact`) ..."""
BRUSH_HEIGHT_M = 0.005
"""... and one below this height (m) touches it at any speed: a swing foot brushing the floor
(a standing sole site reads 0-3 mm; a physics floor would stop it)."""


def foot_contact(points: np.ndarray, fps: float) -> np.ndarray:
    """``(T, P)`` bool: which foot points ``points (T, P, 3)`` (m, Z up) touch the floor: standing
    (below :data:`CONTACT_HEIGHT_M`, slower than 0.15 m/s vertically and
    :data:`STANCE_GLIDE_SPEED_MS` horizontally) or brushing it (below :data:`BRUSH_HEIGHT_M`)."""
    p = np.asarray(points, float)
    if p.shape[0] < 2:
        return p[..., 2] < BRUSH_HEIGHT_M
    vz = np.gradient(p[..., 2], 1.0 / fps, axis=0)
    vh = np.linalg.norm(np.gradient(p[..., :2], 1.0 / fps, axis=0), axis=-1)
    standing = (p[..., 2] < CONTACT_HEIGHT_M) & (np.abs(vz) < 0.15) & (vh < STANCE_GLIDE_SPEED_MS)
    return standing | (p[..., 2] < BRUSH_HEIGHT_M)


def contact_foot_skate(points: np.ndarray, fps: float) -> float:
    """Foot skate (mm per contact phase) of the points touching the floor (:func:`foot_contact`):
    the horizontal path of a heel or toe point over each run of frames in which it stands on the
    floor or brushes it, averaged over the runs (:func:`foot_skate`). A swing heel passing 1 cm
    above the floor at 3 m/s does not count; one passing within 5 mm does, with the stance it
    lands in. ``points (T, P, 3)`` m, Z up."""
    p = np.asarray(points, float)
    if p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"points must be (T, P, 3), got {p.shape}")
    return foot_skate(p, fps, height_tol=CONTACT_HEIGHT_M, vz_tol=np.inf, touching=foot_contact(p, fps))


def foot_skate(points: np.ndarray, fps: float, height_tol: float = 0.03, vz_tol: float = 0.15,
               touching: np.ndarray | None = None) -> float:
    """Mean horizontal slide (mm) of foot points during ground contact, per contact phase.

    Args:
        points: ``(T, P, 3)`` world positions (metres, Z up) of foot points
            (e.g. :func:`foot_points` per frame).
        fps: frame rate.
        height_tol: a point is in contact when it is below this height (metres) ...
        vz_tol: ... and its vertical speed is below this (m/s) ...
        touching: ... and, if given, ``touching[t, p]`` (bool ``(T, P)``) holds: e.g. a physics
            simulation's own contact flags, so that a swing foot passing just above the floor
            does not count.

    Returns:
        The horizontal path length of a point over one contact phase (a run of
        consecutive contact frames, >= 2 frames), averaged over all phases of all
        points, in mm; 0 when there is no contact phase.
    """
    p = np.asarray(points, float)
    if p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"points must be (T, P, 3), got {p.shape}")
    T = p.shape[0]
    if T < 2:
        return 0.0
    vz = np.gradient(p[..., 2], 1.0 / fps, axis=0)
    contact = (p[..., 2] < height_tol) & (np.abs(vz) < vz_tol)
    if touching is not None:
        contact &= np.asarray(touching, bool).reshape(contact.shape)
    step = np.linalg.norm(np.diff(p[..., :2], axis=0), axis=-1)   # (T-1, P)
    slides = []
    for k in range(p.shape[1]):
        run = 0.0
        n = 0
        for i in range(T):
            if contact[i, k]:
                if n > 0:
                    run += step[i - 1, k]
                n += 1
            if (not contact[i, k] or i == T - 1) and n > 0:
                if n >= 2:
                    slides.append(run)
                run, n = 0.0, 0
    return float(np.mean(slides) * 1000.0) if slides else 0.0
