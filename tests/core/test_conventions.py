"""Rotation conventions of totalcap.sim.core.conventions against scipy's Rotation (the oracle).

scipy quaternions are x y z w and its upper-case Euler sequences are intrinsic;
ours are w x y z and ``intrinsic=`` says which. Fixed seeds, float32 and float64
with a tolerance per dtype.
"""
import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from totalcap.sim.core import conventions as cv

TAIT_BRYAN = ["".join(p) for p in itertools.permutations("xyz")]
PROPER = [a + b + a for a in "xyz" for b in "xyz" if a != b]
ORDERS = TAIT_BRYAN + PROPER
# float32 carries ~1e-7 relative error per operation; float64 ~1e-16
TOL = {np.float32: 2e-5, np.float64: 1e-11}
DTYPES = [np.float32, np.float64]


def to_scipy(q):
    """w x y z -> scipy Rotation (x y z w)."""
    q = np.asarray(q, dtype=float)
    return Rotation.from_quat(np.concatenate([q[..., 1:], q[..., :1]], axis=-1))


def from_scipy(r):
    """scipy Rotation -> w x y z."""
    x = r.as_quat()
    return np.concatenate([x[..., 3:], x[..., :3]], axis=-1)


def rot_dist(qa, qb):
    """Angle (rad) between rotations given as w x y z quaternions (sign-agnostic)."""
    return cv.quat_angle(np.asarray(qa, float), np.asarray(qb, float))


def random_quats(rng, n):
    return cv.quat_normalize(rng.normal(size=(n, 4)))


def scipy_seq(order, intrinsic):
    return order.upper() if intrinsic else order.lower()


def random_angles(rng, n, order):
    a = rng.uniform(-np.pi, np.pi, size=(n, 3))
    if order[0] == order[2]:
        a[:, 1] = rng.uniform(0.05, np.pi - 0.05, n)
    else:
        a[:, 1] = rng.uniform(-np.pi / 2 + 0.05, np.pi / 2 - 0.05, n)
    return a


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("intrinsic", [True, False])
@pytest.mark.parametrize("order", ORDERS)
def test_euler_to_quat_matches_scipy(order, intrinsic, dtype):
    rng = np.random.default_rng(100 + ORDERS.index(order))
    ang = random_angles(rng, 200, order).astype(dtype)
    q = cv.euler_to_quat(ang, order, intrinsic=intrinsic)
    assert q.dtype == dtype
    ref = Rotation.from_euler(scipy_seq(order, intrinsic), ang.astype(float))
    assert np.max(rot_dist(q, from_scipy(ref))) < TOL[dtype]
    # matrices too, and the documented composition R = R_a R_b R_c (intrinsic)
    R = cv.euler_to_mat(ang, order, intrinsic=intrinsic)
    np.testing.assert_allclose(R, ref.as_matrix(), atol=TOL[dtype])
    single = [cv.quat_to_mat(cv.axis_angle_to_quat(np.eye(3)["xyz".index(c)], ang[0, i].astype(float))) for i, c in enumerate(order)]
    manual = single[0] @ single[1] @ single[2] if intrinsic else single[2] @ single[1] @ single[0]
    np.testing.assert_allclose(R[0], manual, atol=TOL[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("intrinsic", [True, False])
@pytest.mark.parametrize("order", ORDERS)
def test_quat_to_euler_matches_scipy_and_round_trips(order, intrinsic, dtype):
    rng = np.random.default_rng(200 + ORDERS.index(order))
    q = random_quats(rng, 300)
    ang = cv.quat_to_euler(q.astype(dtype), order, intrinsic=intrinsic)
    assert ang.dtype == dtype
    back = cv.euler_to_quat(ang.astype(float), order, intrinsic=intrinsic)
    assert np.max(rot_dist(back, q)) < 10 * TOL[dtype]
    # away from gimbal lock the angles are unique given the ranges: compare with scipy
    ref = to_scipy(q).as_euler(scipy_seq(order, intrinsic))
    mid = ref[:, 1]
    ok = (np.abs(np.cos(mid)) > 0.1) if order[0] != order[2] else (np.abs(np.sin(mid)) > 0.1)
    assert ok.sum() > 100
    d = np.angle(np.exp(1j * (ang[ok].astype(float) - ref[ok])))  # wrap differences to (-pi, pi]
    assert np.max(np.abs(d)) < 100 * TOL[dtype]
    # documented ranges
    if order[0] != order[2]:
        assert np.all(np.abs(ang[:, 1]) <= np.pi / 2 + 1e-6)
    else:
        assert np.all((ang[:, 1] >= 0) & (ang[:, 1] <= np.pi + 1e-6))
    assert np.all(np.abs(ang[:, [0, 2]]) <= np.pi + 1e-6)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("order", ORDERS)
def test_quat_to_euler_near_gimbal_lock(order, dtype):
    """Round-trip the rotation (not the angles) at and near the singular middle angle."""
    rng = np.random.default_rng(300 + ORDERS.index(order))
    n = 40
    locks = [0.0, np.pi] if order[0] == order[2] else [-np.pi / 2, np.pi / 2]
    for lock, delta in itertools.product(locks, [0.0, 1e-12, 1e-9, 1e-7, 1e-5, 1e-3, -1e-9, -1e-5]):
        ang = rng.uniform(-np.pi, np.pi, size=(n, 3))
        ang[:, 1] = lock + delta
        q = cv.euler_to_quat(ang, order).astype(dtype)
        for intrinsic in (True, False):
            qq = q if intrinsic else cv.euler_to_quat(ang[:, ::-1], order[::-1], intrinsic=True).astype(dtype)
            e = cv.quat_to_euler(qq, order, intrinsic=intrinsic)
            assert np.all(np.isfinite(e))
            back = cv.euler_to_quat(e.astype(float), order, intrinsic=intrinsic)
            err = np.max(rot_dist(back, qq))
            assert err < 10 * TOL[dtype], (lock, delta, intrinsic, err)


@pytest.mark.parametrize("dtype", DTYPES)
def test_quaternion_sign_is_the_same_rotation(dtype):
    rng = np.random.default_rng(4)
    q = random_quats(rng, 200).astype(dtype)
    np.testing.assert_allclose(cv.quat_to_mat(q), cv.quat_to_mat(-q), atol=TOL[dtype])
    for order in ("zxy", "xyz", "zxz"):
        e1 = cv.quat_to_euler(q, order)
        e2 = cv.quat_to_euler(-q, order)
        np.testing.assert_allclose(e1, e2, atol=100 * TOL[dtype])
    np.testing.assert_allclose(cv.quat_to_rotvec(q), cv.quat_to_rotvec(-q), atol=100 * TOL[dtype])
    c = cv.quat_canonical(q)
    assert np.all(c[:, 0] >= 0) and np.all(rot_dist(c, q) < 10 * TOL[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
def test_mat_quat_against_scipy(dtype):
    rng = np.random.default_rng(5)
    q = random_quats(rng, 300)
    R = cv.quat_to_mat(q.astype(dtype))
    assert R.dtype == dtype
    np.testing.assert_allclose(R, to_scipy(q).as_matrix(), atol=TOL[dtype])
    q2 = cv.mat_to_quat(R)
    assert q2.dtype == dtype
    assert np.all(q2[:, 0] >= 0)
    np.testing.assert_allclose(q2, cv.quat_canonical(q), atol=10 * TOL[dtype])
    # proper rotations: orthonormal, det +1
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=TOL[dtype])
    np.testing.assert_allclose(np.linalg.det(R.astype(float)), 1.0, atol=TOL[dtype])


@pytest.mark.parametrize("dtype", DTYPES)
def test_mat_to_quat_180_degrees_and_identity(dtype):
    rng = np.random.default_rng(6)
    axes = rng.normal(size=(100, 3))
    axes = np.concatenate([axes, np.eye(3), -np.eye(3), [[1, 1, 0], [0, 1, -1], [1, 1, 1]]])
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    for angle in (np.pi, np.pi - 1e-7, np.pi - 1e-3, 1e-7, 0.0):
        R = Rotation.from_rotvec(axes * angle).as_matrix().astype(dtype)
        q = cv.mat_to_quat(R)
        np.testing.assert_allclose(np.linalg.norm(q.astype(float), axis=-1), 1.0, atol=TOL[dtype])
        np.testing.assert_allclose(cv.quat_to_mat(q), R, atol=10 * TOL[dtype])
        assert np.max(cv.quat_angle(q)) == pytest.approx(angle, abs=100 * TOL[dtype])


def test_quat_mul_rotate_conj_against_scipy():
    rng = np.random.default_rng(7)
    a, b = random_quats(rng, 100), random_quats(rng, 100)
    v = rng.normal(size=(100, 3))
    ab = cv.quat_mul(a, b)
    assert np.max(rot_dist(ab, from_scipy(to_scipy(a) * to_scipy(b)))) < 1e-12
    np.testing.assert_allclose(cv.quat_to_mat(ab), cv.quat_to_mat(a) @ cv.quat_to_mat(b), atol=1e-12)
    np.testing.assert_allclose(cv.quat_rotate(a, v), to_scipy(a).apply(v), atol=1e-12)
    np.testing.assert_allclose(cv.quat_mul(a, cv.quat_conj(a)), np.tile([1.0, 0, 0, 0], (100, 1)), atol=1e-12)
    np.testing.assert_allclose(cv.quat_angle(a, b), (to_scipy(a).inv() * to_scipy(b)).magnitude(), atol=1e-9)


@pytest.mark.parametrize("dtype", DTYPES)
def test_slerp_endpoints_midpoint_and_short_arc(dtype):
    rng = np.random.default_rng(8)
    a, b = random_quats(rng, 50).astype(dtype), random_quats(rng, 50).astype(dtype)
    tol = 10 * TOL[dtype]
    assert np.max(rot_dist(cv.quat_slerp(a, b, 0.0), a)) < tol
    assert np.max(rot_dist(cv.quat_slerp(a, b, 1.0), b)) < tol
    for t in (0.5, 0.25, 0.9):
        mid = cv.quat_slerp(a, b, t)
        ref = np.stack([from_scipy(Slerp([0, 1], to_scipy(np.stack([a[i], b[i]])))([t]))[0] for i in range(50)])
        assert np.max(rot_dist(mid, ref)) < tol
        # constant angular speed along the shorter arc: angle(a, mid) = t * angle(a, b)
        np.testing.assert_allclose(rot_dist(a, mid), t * rot_dist(a, b), atol=100 * TOL[dtype])
    # b and -b are the same rotation: the same interpolation
    assert np.max(rot_dist(cv.quat_slerp(a, -b, 0.3), cv.quat_slerp(a, b, 0.3))) < tol
    # nearly identical endpoints do not blow up
    tiny = cv.quat_normalize(a.astype(float) + 1e-9)
    assert np.all(np.isfinite(cv.quat_slerp(a.astype(float), tiny, 0.5)))


def test_rotvec_round_trip_near_zero_and_pi():
    rng = np.random.default_rng(9)
    axes = rng.normal(size=(200, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    for angle in (0.0, 1e-12, 1e-9, 1e-6, 1e-3, 1.0, 3.0, np.pi - 1e-6, np.pi - 1e-9):
        rv = axes * angle
        q = cv.rotvec_to_quat(rv)
        assert np.max(rot_dist(q, from_scipy(Rotation.from_rotvec(rv)))) < 1e-12
        np.testing.assert_allclose(cv.quat_to_rotvec(q), rv, atol=1e-9)
        np.testing.assert_allclose(cv.quat_to_rotvec(q), to_scipy(q).as_rotvec(), atol=1e-9)
    # exactly pi: the axis sign is ambiguous, the rotation is not
    q = cv.rotvec_to_quat(axes * np.pi)
    back = cv.quat_to_rotvec(q)
    np.testing.assert_allclose(np.linalg.norm(back, axis=1), np.pi, atol=1e-12)
    assert np.max(rot_dist(cv.rotvec_to_quat(back), q)) < 1e-12
    # beyond pi wraps to the equivalent shorter rotation
    rv = axes * (np.pi + 0.5)
    back = cv.quat_to_rotvec(cv.rotvec_to_quat(rv))
    np.testing.assert_allclose(back, -axes * (np.pi - 0.5), atol=1e-9)
    # float32 input
    rv32 = (axes * 0.7).astype(np.float32)
    np.testing.assert_allclose(cv.quat_to_rotvec(cv.rotvec_to_quat(rv32)), rv32, atol=1e-6)


def test_yup_to_zup_mapping():
    A = cv.YUP_TO_ZUP
    np.testing.assert_allclose(A @ [0, 1, 0], [0, 0, 1], atol=0)  # Y-up's up becomes Z-up's up
    np.testing.assert_allclose(A @ [1, 0, 0], [1, 0, 0], atol=0)  # x stays
    np.testing.assert_allclose(A @ [0, 0, 1], [0, -1, 0], atol=0)  # right-handed: z -> -y
    np.testing.assert_allclose(A, Rotation.from_rotvec([np.pi / 2, 0, 0]).as_matrix(), atol=1e-15)
    np.testing.assert_allclose(cv.ZUP_TO_YUP @ A, np.eye(3), atol=0)
    p = np.random.default_rng(10).normal(size=(5, 7, 3))
    np.testing.assert_allclose(cv.yup_to_zup_points(p), p @ A.T, atol=1e-15)
    np.testing.assert_allclose(cv.zup_to_yup_points(cv.yup_to_zup_points(p)), p, atol=1e-15)
    assert np.all(cv.yup_to_zup_points(np.array([0.0, 1.7, 0.0])) == [0, 0, 1.7])


@pytest.mark.parametrize("up", ["x", "y", "z", "-x", "-y", "-z", "Y"])
def test_up_axis_to_zup(up):
    A = cv.up_axis_to_zup(up)
    axis = np.zeros(3)
    axis["xyz".index(up[-1].lower())] = -1.0 if up.startswith("-") else 1.0
    np.testing.assert_allclose(A @ axis, [0, 0, 1], atol=0)
    np.testing.assert_allclose(A @ A.T, np.eye(3), atol=0)
    assert np.linalg.det(A) == pytest.approx(1.0)
    # change_frame_rot keeps the rest pose the identity and conjugates rotations consistently
    rng = np.random.default_rng(11)
    R = cv.quat_to_mat(random_quats(rng, 10))
    v = rng.normal(size=(10, 3))
    R2 = cv.change_frame_rot(R, A)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R2, v @ A.T), np.einsum("nij,nj->ni", R, v) @ A.T, atol=1e-12)
    np.testing.assert_allclose(cv.change_frame_rot(np.eye(3), A), np.eye(3), atol=1e-15)


def test_up_axis_unknown_raises():
    with pytest.raises(ValueError, match="unknown up axis"):
        cv.up_axis_to_zup("w")


def test_axis_angle_and_rotation_between():
    rng = np.random.default_rng(12)
    axis = rng.normal(size=(50, 3))
    angle = rng.uniform(-np.pi, np.pi, 50)
    q = cv.axis_angle_to_quat(axis, angle)
    unit = axis / np.linalg.norm(axis, axis=1, keepdims=True)
    assert np.max(rot_dist(q, from_scipy(Rotation.from_rotvec(unit * angle[:, None])))) < 1e-12
    a, b = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    b[0] = -a[0] * 2.0  # opposite directions
    b[1] = a[1] * 3.0   # same direction
    qab = cv.rotation_between(a, b)
    ua, ub = a / np.linalg.norm(a, axis=1, keepdims=True), b / np.linalg.norm(b, axis=1, keepdims=True)
    np.testing.assert_allclose(cv.quat_rotate(qab, ua), ub, atol=1e-9)
    # smallest rotation: its angle is the angle between the vectors
    np.testing.assert_allclose(cv.quat_angle(qab), np.arccos(np.clip(np.sum(ua * ub, 1), -1, 1)), atol=1e-7)
    for v in ([1.0, 0, 0], [0, 1.0, 0]):  # opposite along the fallback axes
        qq = cv.rotation_between(np.array(v), -np.array(v))
        np.testing.assert_allclose(cv.quat_rotate(qq, np.array(v)), -np.array(v), atol=1e-12)


def test_quat_fix_sign_makes_a_continuous_track():
    rng = np.random.default_rng(13)
    track = cv.quat_normalize(np.cumsum(rng.normal(scale=0.05, size=(100, 3, 4)), axis=0) + [1, 0, 0, 0])
    flips = rng.random((100, 3)) < 0.5
    noisy = np.where(flips[..., None], -track, track)
    fixed = cv.quat_fix_sign(noisy)
    assert np.all(np.sum(fixed[1:] * fixed[:-1], axis=-1) > 0)
    assert np.max(rot_dist(fixed, track)) < 1e-12
