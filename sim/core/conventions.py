"""The project's conventions, stated once.

Inside the code
---------------
* Units: **metres, seconds, radians**.
* World frame: **Z up**. A subject's rest pose faces **+X**, its left is **+Y**.
* Quaternions: **w x y z** (MuJoCo's order), unit norm, ``q`` and ``-q`` are the
  same rotation. Arrays of quaternions have shape ``(..., 4)``.
* Rotation matrices act on **column vectors**: ``v_world = R @ v_body``.
  A body's global rotation is ``G_child = G_parent @ L_child`` and so the local
  rotation is ``L = G_parent.T @ G_child``. Quaternion products follow the same
  order: ``q_child = q_parent ⊗ q_local``.
* Euler angles: an ``order`` string of three axis letters. Upper case or lower
  case does **not** change the meaning here; ``intrinsic=True`` (the default, the
  BVH meaning) composes the rotations about the moving axes, i.e.
  ``R = R_a(α) @ R_b(β) @ R_c(γ)`` for order ``"abc"``; ``intrinsic=False``
  composes about the fixed axes, ``R = R_c(γ) @ R_b(β) @ R_a(α)``.
  (scipy's ``Rotation`` uses upper case for intrinsic and x y z w quaternions;
  MuJoCo's ``mju_euler2Quat`` uses lower case for intrinsic. Neither convention
  leaks past this module.)

Files
-----
Each file format converts to these conventions in its reader and back in its
writer, nowhere else:

* TotalCapture / Vicon: **Y up**, positions in **inches** (ground truth) or
  metres (``calibration.cal``). :data:`YUP_TO_ZUP` maps a Y-up vector to Z-up.
* BVH: no unit (detected from the skeleton height), often Y up.
"""
from __future__ import annotations

import numpy as np

INCH = 0.0254
"""One inch in metres."""

GRAVITY = 9.81
"""Standard gravity magnitude used throughout, m/s²  (MuJoCo's default 9.81)."""

# ---------------------------------------------------------------------------
# Frames
# ---------------------------------------------------------------------------
YUP_TO_ZUP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""Rotation taking Y-up world coordinates to Z-up ones: (x, y, z) -> (x, -z, y).

A +90° rotation about X. Its transpose maps Z-up to Y-up.
"""
ZUP_TO_YUP = YUP_TO_ZUP.T

_UP_AXIS_TO_ZUP = {
    "z": np.eye(3),
    "y": YUP_TO_ZUP,
    "x": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]),  # x->z, y->x, z->y
    "-z": np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),
    "-y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]]),
    "-x": np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]]),  # -x->z, y->x, z->-y
}


def up_axis_to_zup(up: str) -> np.ndarray:
    """Rotation (3, 3) taking a frame whose up axis is ``up`` ('x', 'y', 'z', '-x', '-y', '-z') to Z-up."""
    try:
        return _UP_AXIS_TO_ZUP[up.lower()].copy()
    except KeyError:
        raise ValueError(f"unknown up axis {up!r}; expected one of {sorted(_UP_AXIS_TO_ZUP)}") from None


def yup_to_zup_points(p: np.ndarray) -> np.ndarray:
    """Points ``(..., 3)`` in a Y-up frame -> the same points in the Z-up frame."""
    return np.asarray(p) @ YUP_TO_ZUP.T


def zup_to_yup_points(p: np.ndarray) -> np.ndarray:
    """Points ``(..., 3)`` in the Z-up frame -> the Y-up frame (inverse of :func:`yup_to_zup_points`)."""
    return np.asarray(p) @ YUP_TO_ZUP


def change_frame_rot(R: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Express rotations ``R (..., 3, 3)`` in a new world frame ``p' = A p``: ``A R Aᵀ``.

    Used for orientations whose body frame is world-aligned at rest (so the rest
    pose stays the identity in both frames).
    """
    return A @ R @ A.T


# ---------------------------------------------------------------------------
# Quaternions (w x y z)
# ---------------------------------------------------------------------------
def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) ``(..., 4)`` (w x y z); raises on a zero quaternion."""
    q = np.asarray(q, dtype=float if np.asarray(q).dtype.kind in "iu" else None)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n == 0):
        raise ValueError("zero-length quaternion")
    return q / n


def quat_canonical(q: np.ndarray) -> np.ndarray:
    """The sign of ``q`` (w x y z) with ``w >= 0`` (q and -q are the same rotation)."""
    q = np.asarray(q)
    return np.where(q[..., :1] < 0, -q, q)


def quat_conj(q: np.ndarray) -> np.ndarray:
    """Conjugate (= inverse for unit quaternions), w x y z."""
    q = np.asarray(q)
    return q * np.array([1, -1, -1, -1], dtype=q.dtype)


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` (w x y z), broadcasting; ``R(a⊗b) = R(a) @ R(b)``."""
    a = np.asarray(a)
    b = np.asarray(b)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate vectors ``v (..., 3)`` by unit quaternions ``q (..., 4)`` (w x y z)."""
    q = np.asarray(q)
    v = np.asarray(v)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) ``(..., 4)`` w x y z -> rotation matrices ``(..., 3, 3)`` (column vectors)."""
    q = np.asarray(q)
    w, x, y, z = np.moveaxis(q, -1, 0)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    m = np.stack(
        [
            1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
            2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
            2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
        ],
        axis=-1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def mat_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> unit quaternions ``(..., 4)`` w x y z with ``w >= 0``.

    Shepperd's method: picks the largest of (w, x, y, z) to divide by, so it is
    accurate for every rotation, including 180°.
    """
    R = np.asarray(R)
    shape = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    k = np.argmax(cand, axis=-1)
    q = np.empty((R.shape[0], 4), dtype=R.dtype if R.dtype.kind == "f" else float)
    for case in range(4):
        idx = k == case
        if not np.any(idx):
            continue
        r = R[idx]
        a00, a11, a22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
        if case == 0:
            s = np.sqrt(1.0 + a00 + a11 + a22) * 2
            q[idx] = np.stack([0.25 * s, (r[:, 2, 1] - r[:, 1, 2]) / s, (r[:, 0, 2] - r[:, 2, 0]) / s,
                               (r[:, 1, 0] - r[:, 0, 1]) / s], -1)
        elif case == 1:
            s = np.sqrt(1.0 + a00 - a11 - a22) * 2
            q[idx] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / s, 0.25 * s, (r[:, 0, 1] + r[:, 1, 0]) / s,
                               (r[:, 0, 2] + r[:, 2, 0]) / s], -1)
        elif case == 2:
            s = np.sqrt(1.0 - a00 + a11 - a22) * 2
            q[idx] = np.stack([(r[:, 0, 2] - r[:, 2, 0]) / s, (r[:, 0, 1] + r[:, 1, 0]) / s, 0.25 * s,
                               (r[:, 1, 2] + r[:, 2, 1]) / s], -1)
        else:
            s = np.sqrt(1.0 - a00 - a11 + a22) * 2
            q[idx] = np.stack([(r[:, 1, 0] - r[:, 0, 1]) / s, (r[:, 0, 2] + r[:, 2, 0]) / s,
                               (r[:, 1, 2] + r[:, 2, 1]) / s, 0.25 * s], -1)
    q = quat_canonical(q / np.linalg.norm(q, axis=-1, keepdims=True))
    return q.reshape(shape + (4,))


def axis_angle_to_quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Axis ``(..., 3)`` (normalised here) and angle ``(...)`` in radians -> quaternion w x y z."""
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis = axis / np.where(n == 0, 1.0, n)
    h = 0.5 * angle[..., None]
    return np.concatenate([np.cos(h), np.sin(h) * axis], axis=-1)


def rotvec_to_quat(rv: np.ndarray) -> np.ndarray:
    """Rotation vector ``(..., 3)`` (axis × angle, radians) -> quaternion w x y z."""
    rv = np.asarray(rv, dtype=float)
    ang = np.linalg.norm(rv, axis=-1)
    h = 0.5 * ang
    # sin(h)/ang with a series near 0
    small = ang < 1e-8
    k = np.where(small, 0.5 - ang**2 / 48.0, np.sin(h) / np.where(small, 1.0, ang))
    return np.concatenate([np.cos(h)[..., None], rv * k[..., None]], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Quaternion w x y z ``(..., 4)`` -> rotation vector ``(..., 3)`` with angle in [0, π]."""
    q = quat_canonical(np.asarray(q, dtype=float))
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    ang = 2.0 * np.arctan2(s, q[..., 0])
    small = s < 1e-8
    k = np.where(small, 2.0 / np.where(small, np.maximum(q[..., 0], 1e-300), 1.0), ang / np.where(small, 1.0, s))
    return v * k[..., None]


def quat_angle(a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
    """Rotation angle (radians, in [0, π]) of ``a`` or, given ``b``, of ``a⁻¹ ⊗ b`` (w x y z)."""
    q = np.asarray(a) if b is None else quat_mul(quat_conj(a), b)
    w = np.abs(q[..., 0]) / np.linalg.norm(q, axis=-1)
    v = np.linalg.norm(q[..., 1:], axis=-1) / np.linalg.norm(q, axis=-1)
    return 2.0 * np.arctan2(v, w)


def quat_slerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Spherical interpolation from ``a`` (t=0) to ``b`` (t=1) along the shorter arc (w x y z).

    ``a, b (..., 4)``; ``t`` broadcasts against ``a[..., 0]``.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    t = np.asarray(t, dtype=float)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.abs(dot)
    dot = np.clip(dot, -1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    near = sin < 1e-6
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(near, 1.0, sin))
    wb = np.where(near, t, np.sin(t * theta) / np.where(near, 1.0, sin))
    return quat_normalize(wa * a + wb * b)


def quat_fix_sign(q: np.ndarray, axis: int = 0) -> np.ndarray:
    """Flip signs along ``axis`` (time) so consecutive quaternions have a positive dot product."""
    q = np.array(q, dtype=float, copy=True)
    q = np.moveaxis(q, axis, 0)
    for i in range(1, q.shape[0]):
        d = np.sum(q[i] * q[i - 1], axis=-1, keepdims=True)
        q[i] = np.where(d < 0, -q[i], q[i])
    return np.moveaxis(q, 0, axis)


# ---------------------------------------------------------------------------
# Euler angles
# ---------------------------------------------------------------------------
_AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}


def _check_order(order: str) -> str:
    o = order.lower()
    if len(o) != 3 or any(c not in "xyz" for c in o) or o[0] == o[1] or o[1] == o[2]:
        raise ValueError(f"invalid Euler order {order!r}: three of x, y, z, no axis twice in a row")
    return o


def euler_to_quat(angles: np.ndarray, order: str, intrinsic: bool = True) -> np.ndarray:
    """Euler angles ``(..., 3)`` in radians, listed in ``order`` -> quaternions ``(..., 4)`` w x y z.

    ``intrinsic=True``: ``R = R_a(angles[...,0]) @ R_b(angles[...,1]) @ R_c(angles[...,2])``
    for ``order = "abc"`` (rotations about the moving axes: the BVH channel meaning).
    ``intrinsic=False``: about the fixed axes, ``R = R_c @ R_b @ R_a``.
    Proper Euler orders (``"zxz"``) are allowed.
    """
    o = _check_order(order)
    angles = np.asarray(angles, dtype=float if np.asarray(angles).dtype.kind != "f" else None)
    qs = [axis_angle_to_quat(np.broadcast_to(_AXES[c], angles.shape[:-1] + (3,)), angles[..., i]).astype(angles.dtype)
          for i, c in enumerate(o)]
    if intrinsic:
        return quat_mul(quat_mul(qs[0], qs[1]), qs[2])
    return quat_mul(quat_mul(qs[2], qs[1]), qs[0])


def quat_to_euler(q: np.ndarray, order: str, intrinsic: bool = True) -> np.ndarray:
    """Inverse of :func:`euler_to_quat`: quaternions w x y z ``(..., 4)`` -> angles ``(..., 3)`` radians.

    Near gimbal lock the split between the first and last angle is arbitrary
    (at exact lock the third angle is 0); the rotation is still exact: the middle
    angle comes from ``atan2`` (no ``arcsin`` loss near ±90°) and the third angle
    from the residual rotation once the first two are fixed.
    Tait-Bryan middle angle in [-π/2, π/2], proper-Euler middle angle in [0, π],
    the others in (-π, π]. Computed in float64; float32 input gives float32 output.
    """
    o = _check_order(order)
    if not intrinsic:
        # extrinsic abc == intrinsic cba with reversed angle list
        return quat_to_euler(q, o[::-1], intrinsic=True)[..., ::-1]
    q_in = np.asarray(q)
    out_dtype = q_in.dtype if q_in.dtype.kind == "f" else np.float64
    q = quat_normalize(q_in.astype(np.float64))
    R = quat_to_mat(q)
    i, j, k = ("xyz".index(c) for c in o)
    proper = i == k
    if proper:
        k = 3 - i - j
    # parity: +1 if (i, j, k) is an even permutation
    sign = 1.0 if (i, j, k) in ((0, 1, 2), (1, 2, 0), (2, 0, 1)) else -1.0
    if not proper:
        # R = R_i(a) R_j(b) R_k(c): R[i,k] = sign*sin(b), |cos b| = |(R[i,i], R[i,j])|
        b = np.arctan2(sign * R[..., i, k], np.hypot(R[..., i, i], R[..., i, j]))
        ya, xa = -sign * R[..., j, k], R[..., k, k]
    else:
        # R = R_i(a) R_j(b) R_i(c): R[i,i] = cos(b)
        b = np.arctan2(np.hypot(R[..., i, j], R[..., i, k]), R[..., i, i])
        ya, xa = R[..., j, i], -sign * R[..., k, i]
    # a from the last column (scaled by |sin b| or |cos b|); at exact lock from the j column.
    # An error e in a costs only e*|cos b| (resp. |sin b|) in the rotation, as c is solved below.
    lock = np.hypot(ya, xa) < 1e-12
    a = np.where(lock, np.arctan2(sign * R[..., k, j], R[..., j, j]), np.arctan2(ya, xa))
    # c: the residual (R_i(a) R_j(b))^-1 R is a rotation about the third axis
    qa = axis_angle_to_quat(np.broadcast_to(_AXES[o[0]], a.shape + (3,)), a)
    qb = axis_angle_to_quat(np.broadcast_to(_AXES[o[1]], b.shape + (3,)), b)
    r = quat_mul(quat_conj(quat_mul(qa, qb)), q)
    c = 2.0 * np.arctan2(r[..., 1 + "xyz".index(o[2])], r[..., 0])
    c = np.where(c > np.pi, c - 2 * np.pi, np.where(c <= -np.pi, c + 2 * np.pi, c))
    return np.stack([a, b, c], axis=-1).astype(out_dtype)


def euler_to_mat(angles: np.ndarray, order: str, intrinsic: bool = True) -> np.ndarray:
    """Euler angles (radians) -> rotation matrices ``(..., 3, 3)``; see :func:`euler_to_quat`."""
    return quat_to_mat(euler_to_quat(angles, order, intrinsic))


# ---------------------------------------------------------------------------
# Small helpers on matrices
# ---------------------------------------------------------------------------
def rot_x(a: float) -> np.ndarray:
    """Rotation matrix (3, 3) about X by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)


def rot_y(a: float) -> np.ndarray:
    """Rotation matrix (3, 3) about Y by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)


def rot_z(a: float) -> np.ndarray:
    """Rotation matrix (3, 3) about Z by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=float)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation quaternion (w x y z) taking direction ``a (..., 3)`` onto ``b (..., 3)``."""
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    b = b / np.linalg.norm(b, axis=-1, keepdims=True)
    d = np.sum(a * b, axis=-1)
    c = np.cross(a, b)
    q = np.concatenate([(1.0 + d)[..., None], c], axis=-1)
    # opposite vectors: rotate 180° about any axis orthogonal to a
    opp = d < -1 + 1e-9
    if np.any(opp):
        ortho = np.cross(a, np.array([1.0, 0.0, 0.0]))
        bad = np.linalg.norm(ortho, axis=-1) < 1e-6
        ortho = np.where(bad[..., None], np.cross(a, np.array([0.0, 1.0, 0.0])), ortho)
        q = np.where(opp[..., None], np.concatenate([np.zeros_like(d)[..., None], ortho], -1), q)
    return quat_normalize(q)
