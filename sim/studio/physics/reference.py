"""Reference preparation for the physics playback: the kinematic trajectory re-grounded
(:func:`reference_floor_shift`), its stance feet planted on the floor
(:func:`totalcap.sim.studio.ground_contact.plant_stance_feet`, shared with the kinematic playback)
and heels the reference glides along the floor lifted clear (:func:`clear_gliding_heels`); see
:mod:`totalcap.sim.studio.physics` for why. All take and change MuJoCo ``qpos (T, nq)`` of the
humanoid, m and w x y z quaternions, Z up."""
from __future__ import annotations

import mujoco
import numpy as np

from totalcap.sim.core import conventions as cv
from totalcap.sim.studio.ground_contact import plant_stance_feet
from totalcap.sim.studio.humanoid import Humanoid
from totalcap.sim.studio.physics.config import PhysicsConfig
from totalcap.sim.studio.playback import differentiate_qpos, geom_lowest_z


def reference_floor_shift(humanoid: Humanoid, qpos: np.ndarray) -> float:
    """Vertical shift (m) that puts the median over frames of the humanoid's lowest body
    point on the floor z = 0, for the trajectory ``qpos (T, nq)``."""
    m = humanoid.model
    d = mujoco.MjData(m)
    low = np.empty(len(qpos))
    geoms = list(humanoid.body_geom_ids)
    for i, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        low[i] = geom_lowest_z(m, d, geoms).min()
    return -float(np.median(low)) if len(low) else 0.0


def _body_mesh_vertices(humanoid: Humanoid, name: str) -> np.ndarray:
    """``(n, 3)`` the mesh vertices of body ``name``'s geoms in the body frame, m."""
    m = humanoid.model
    b = humanoid.body_ids[name]
    verts = []
    for g in humanoid.body_geom_ids:
        if int(m.geom_bodyid[g]) != b or m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH:
            continue
        a = m.mesh_vertadr[m.geom_dataid[g]]
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, m.geom_quat[g])
        verts.append(m.geom_pos[g] + np.asarray(m.mesh_vert[a:a + m.mesh_vertnum[m.geom_dataid[g]]], float)
                     @ R.reshape(3, 3).T)
    return np.vstack(verts) if verts else np.zeros((0, 3))


def clear_gliding_heels(humanoid: Humanoid, qpos: np.ndarray, fps: float, glide_speed: float,
                        clearance: float = 0.003, max_pitch: float = np.deg2rad(25.0)) -> np.ndarray:
    """Pitch the reference's feet toe-down where their heel glides along the floor; returns
    the angles ``(T, 2)`` (rad) applied to the left, right foot (``qpos (T, nq)`` is changed
    in place).

    A heel that the reference has within ``clearance`` (m) of the floor z = 0 while it moves
    horizontally faster than ``glide_speed`` (m/s) cannot happen on a floor with friction
    (real heels touch down at well under 1 m/s and stop within a few cm): the simulated heel
    would catch at the first touch and the foot land short of the reference's footprint.
    Such frames get the foot turned about its own lateral (y) axis, toe down, by the least
    angle (in 1° steps up to ``max_pitch``) that lifts the whole foot to ``clearance`` (a
    foot that no such angle clears, e.g. a flat one sliding, is left alone: the held
    contacts deal with it); the angles are spread over ±3 frames and smoothed, so that the
    finite-difference accelerations stay small. The heel then comes down when the reference
    has slowed it, with the speed it has by then: a heel strike.
    """
    m = humanoid.model
    d = mujoco.MjData(m)
    T = len(qpos)
    out = np.zeros((T, 2))
    if T < 3 or glide_speed <= 0:
        return out
    angles = np.deg2rad(np.arange(1.0, np.rad2deg(max_pitch) + 0.5))
    c, s = np.cos(angles), np.sin(angles)
    Ry = np.zeros((len(angles), 3, 3))                 # rotations about y by each angle (toe down)
    Ry[:, 0, 0], Ry[:, 0, 2], Ry[:, 1, 1], Ry[:, 2, 0], Ry[:, 2, 2] = c, s, 1.0, -s, c
    for f, name in enumerate(("LeftFoot", "RightFoot")):
        b = humanoid.body_ids[name]
        V = _body_mesh_vertices(humanoid, name)
        rear = V[:, 0] < 0.0
        if not rear.any():
            continue
        W = np.empty((T, len(V), 3))
        Rb = np.empty((T, 3, 3))
        for i in range(T):
            d.qpos[:] = qpos[i]
            mujoco.mj_kinematics(m, d)
            Rb[i] = d.xmat[b].reshape(3, 3)
            W[i] = d.xpos[b] + V @ Rb[i].T
        low = np.flatnonzero(rear)[np.argmin(W[:, rear, 2], axis=1)]
        z = W[np.arange(T), low, 2]
        v = np.linalg.norm(np.gradient(W[..., :2], 1.0 / fps, axis=0), axis=-1)[np.arange(T), low]
        beta = np.zeros(T)
        for i in np.flatnonzero((z < clearance) & (v > glide_speed)):
            base = W[i, 0, 2] - (Rb[i] @ V[0])[2]             # the body origin's height
            lows = base + np.einsum("ij,akj,k->ai", V, Ry, Rb[i][2]).min(axis=1)   # whole sole
            ok = np.flatnonzero(lows >= clearance)
            beta[i] = angles[ok[0]] if len(ok) else 0.0       # a flat gliding foot: left to the contacts
        if not beta.any():
            continue
        k = 3       # spread (running max over ±k frames), then smooth (moving average)
        beta = np.lib.stride_tricks.sliding_window_view(np.pad(beta, k, mode="edge"), 2 * k + 1).max(axis=1)
        beta = np.convolve(np.pad(beta, k, mode="edge"), np.ones(2 * k + 1) / (2 * k + 1), mode="valid")
        adr = int(m.jnt_qposadr[m.joint(name).id])
        rot = np.stack([np.cos(beta / 2), np.zeros(T), np.sin(beta / 2), np.zeros(T)], axis=1)
        qpos[:, adr:adr + 4] = cv.quat_mul(qpos[:, adr:adr + 4], rot)
        out[:, f] = beta
    return out


def prepare_reference(humanoid: Humanoid, qpos: np.ndarray, fps: float, cfg: PhysicsConfig,
                      log) -> tuple[np.ndarray, np.ndarray] | None:
    """The reference's preparation, in place on ``qpos (T, nq)`` as ``cfg`` asks: re-grounded
    (:func:`reference_floor_shift`), stance feet planted (:func:`plant_stance_feet`), gliding heels
    cleared (:func:`clear_gliding_heels`); what each did goes to ``log`` (a
    :class:`~totalcap.sim.studio.physics.playback.PhysicsLog`). Returns the re-differentiated
    ``(qvel, qacc)`` when planting or clearing changed the poses, None otherwise."""
    if cfg.reground and len(qpos):
        log.reference_shift_m = reference_floor_shift(humanoid, qpos)
        qpos[:, 2] += log.reference_shift_m
    changed = False
    if cfg.plant_feet and len(qpos):
        root, feet = plant_stance_feet(humanoid, qpos, fps)
        log.plant_root_max_mm = float(np.max(np.abs(root), initial=0.0) * 1000.0)
        log.plant_foot_max_mm = float(np.max(np.abs(feet), initial=0.0) * 1000.0)
        changed = True
    if cfg.glide_speed > 0 and len(qpos):
        pitch = clear_gliding_heels(humanoid, qpos, fps, cfg.glide_speed)
        log.heel_lift_frames = int(np.count_nonzero(pitch.max(axis=1) > 0))
        log.heel_lift_max_deg = float(np.rad2deg(pitch.max(initial=0.0)))
        changed = True
    if changed:
        return differentiate_qpos(humanoid.model, qpos, 1.0 / fps)
    return None
