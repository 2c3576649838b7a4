"""Reference preparation for the physics playback: the kinematic trajectory re-grounded
(:func:`reference_floor_shift`), its stance feet planted on the floor (:func:`plant_stance_feet`)
and heels the reference glides along the floor lifted clear (:func:`clear_gliding_heels`); see
:mod:`totalcap.sim.studio.physics` for why. All take and change MuJoCo ``qpos (T, nq)`` of the
humanoid, m and w x y z quaternions, Z up."""
from __future__ import annotations

import mujoco
import numpy as np
from scipy.ndimage import gaussian_filter1d

from totalcap.sim.core import conventions as cv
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


def _two_bone(m: mujoco.MjModel, d: mujoco.MjData, hb: int, kb: int, ab: int, hq: int, kq: int,
              target: np.ndarray) -> None:
    """Move the ankle (body ``ab``) of the leg hip ``hb`` – knee ``kb`` to ``target`` (world, m),
    analytically: the knee flexes about its own y axis (the lateral axis of the world-aligned
    rest frame; positive = the shank swings back) to the hip–target distance (law of cosines,
    within reach), then the hip turns the leg onto the target by the least rotation. Changes
    ``d.qpos`` (the hip and knee ball joints at ``hq``, ``kq``) and runs ``mj_kinematics``."""
    H, K, A = d.xpos[hb].copy(), d.xpos[kb].copy(), d.xpos[ab].copy()
    l1, l2 = np.linalg.norm(K - H), np.linalg.norm(A - K)
    dist = np.clip(np.linalg.norm(target - H), abs(l1 - l2) + 1e-4, l1 + l2 - 1e-4)
    cur = np.arccos(np.clip(np.dot(H - K, A - K) / (l1 * l2), -1.0, 1.0))        # interior knee angle
    want = np.arccos(np.clip((l1 * l1 + l2 * l2 - dist * dist) / (2 * l1 * l2), -1.0, 1.0))
    flex = cur - want
    d.qpos[kq:kq + 4] = cv.quat_mul(d.qpos[kq:kq + 4],
                                    cv.axis_angle_to_quat(np.array([0.0, 1.0, 0.0]), flex))
    mujoco.mj_kinematics(m, d)
    a, b = d.xpos[ab] - H, target - H
    axis = np.cross(a, b)
    n = np.linalg.norm(axis)
    if n > 1e-12:
        ang = np.arctan2(n, np.dot(a, b))
        turn = cv.axis_angle_to_quat(axis / n, ang)                  # world rotation, a -> b
        hip_world = cv.quat_mul(turn, d.xquat[hb])
        parent = d.xquat[int(m.body_parentid[hb])]
        d.qpos[hq:hq + 4] = cv.quat_mul(cv.quat_conj(parent), hip_world)
        mujoco.mj_kinematics(m, d)


def plant_stance_feet(humanoid: Humanoid, qpos: np.ndarray, fps: float, stance_height: float = 0.03,
                      stance_speed: float = 0.3, smooth_s: float = 0.05, max_shift: float = 0.08,
                      iterations: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Put the reference's stance feet on the floor z = 0; returns ``(root (T,), feet (T, 2))``,
    the vertical shifts (m) applied to the root and to the left, right foot (``qpos (T, nq)``
    is changed in place).

    A retargeted clip's stance feet hover over the floor or sink into it by a few centimetres
    where the source's legs and floor differ from the humanoid's (CMU 131_01 on the default
    humanoid: a stance foot 25 mm up in single support, another 55 mm down after a landing;
    the recording's floor also drifts). Played through physics, a hovering stance leaves the
    body in free fall (both feet off the floor: 10 % of that clip's frames, unplanted) and it
    lands hard;
    a sinking foot is stopped by the floor at the speed the reference drove it down. Here a
    foot is in stance where its lowest point is below ``stance_height`` (m) and moves slower
    than ``stance_speed`` (m/s). Per frame with a stance foot, the root
    moves vertically so that the highest stance foot touches the floor (interpolated across
    frames without one, so a jump or a flight phase keeps its height profile), and every
    other stance foot is raised by shortening its leg (the knee flexed to the hip–ankle
    distance and the hip turned onto the target, analytically, then hip and knee flexion
    refined by ``iterations`` damped least-squares steps on the foot's position), and the ankle
    restores the foot's orientation. Both shifts are smoothed over ``smooth_s`` (Gaussian
    σ, s) and capped at ``max_shift`` (m). A foot in the air is carried by the root shift
    only.
    """
    m = humanoid.model
    T = len(qpos)
    root_shift, foot_shift = np.zeros(T), np.zeros((T, 2))
    if T < 3:
        return root_shift, foot_shift
    z, stance = _stance_feet(humanoid, qpos, fps, stance_height, stance_speed)
    sigma = max(smooth_s * fps, 1e-6)
    any_st = stance.any(axis=1)
    if not any_st.any():
        return root_shift, foot_shift
    top = np.where(stance, z, -np.inf).max(axis=1)                                # highest stance foot
    idx = np.flatnonzero(any_st)
    root_shift = np.clip(gaussian_filter1d(np.interp(np.arange(T), idx, -top[idx]), sigma, mode="nearest"),
                         -max_shift, max_shift)
    qpos[:, 2] += root_shift
    zr = z + root_shift[:, None]
    foot_shift = np.clip(gaussian_filter1d(np.where(stance, -zr, 0.0), sigma, axis=0, mode="nearest"),
                         -max_shift, max_shift)
    foot_shift[np.abs(foot_shift) < 1e-4] = 0.0
    d = mujoco.MjData(m)
    for f, side in enumerate(("Left", "Right")):
        _raise_feet(humanoid, d, qpos, side, foot_shift[:, f], iterations)
    return root_shift, foot_shift


def _stance_feet(humanoid: Humanoid, qpos: np.ndarray, fps: float, stance_height: float,
                 stance_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """``(z (T, 2), stance (T, 2))``: the lowest point of the left, right foot (m above the floor)
    and whether the foot is in stance (lower than ``stance_height``, slower than ``stance_speed``),
    for the trajectory ``qpos (T, nq)``."""
    m = humanoid.model
    d = mujoco.MjData(m)
    T = len(qpos)
    fb = [humanoid.body_ids[n] for n in ("LeftFoot", "RightFoot")]
    geoms = [[g for g in humanoid.body_geom_ids if int(m.geom_bodyid[g]) == b] for b in fb]
    z = np.empty((T, 2))                                 # each foot's lowest point, m
    xy = np.empty((T, 2, 2))                             # and its body origin, horizontally
    for i in range(T):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        z[i] = [geom_lowest_z(m, d, g).min() for g in geoms]
        xy[i] = d.xpos[fb, :2]
    speed = np.linalg.norm(np.gradient(xy, 1.0 / fps, axis=0), axis=-1)           # (T, 2)
    speed = np.hypot(speed, np.gradient(z, 1.0 / fps, axis=0))                      # and vertically
    return z, (z < stance_height) & (speed < stance_speed)


def _raise_feet(humanoid: Humanoid, d: mujoco.MjData, qpos: np.ndarray, side: str, shift: np.ndarray,
                iterations: int) -> None:
    """Move the ``side`` ("Left", "Right") foot of ``qpos (T, nq)`` (in place) up by ``shift (T,)``
    (m) where it is not zero: the leg by :func:`_two_bone`, refined by ``iterations`` damped
    least-squares steps of hip and knee flexion on the foot's position, the foot's orientation
    kept by the ankle."""
    m = humanoid.model
    fb = humanoid.body_ids[f"{side}Foot"]
    hip, knee, ankle = (m.joint(f"{side}{j}") for j in ("UpLeg", "Leg", "Foot"))
    hb, kb = int(m.jnt_bodyid[hip.id]), int(m.jnt_bodyid[knee.id])
    hq, kq, aq = (int(j.qposadr[0]) for j in (hip, knee, ankle))
    cols = [int(hip.dofadr[0]) + k for k in range(3)] + [int(knee.dofadr[0]) + 1]   # knee: flexion (y)
    jp = np.zeros((3, m.nv))
    dq = np.zeros(m.nv)
    for i in np.flatnonzero(shift):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        target = d.xpos[fb] + [0.0, 0.0, shift[i]]
        quat = d.xquat[fb].copy()
        _two_bone(m, d, hb, kb, fb, hq, kq, target)
        for _ in range(iterations):          # refine (the leg is bent now: no singularity)
            e = target - d.xpos[fb]
            if np.linalg.norm(e) < 1e-5:
                break
            mujoco.mj_jacBody(m, d, jp, None, fb)
            J = jp[:, cols]
            dq[:] = 0.0
            dq[cols] = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(3), e)
            mujoco.mj_integratePos(m, d.qpos, dq, 1.0)
            mujoco.mj_kinematics(m, d)
        d.qpos[aq:aq + 4] = cv.quat_mul(cv.quat_conj(d.xquat[kb]), quat)     # the foot's orientation back
        qpos[i] = d.qpos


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
