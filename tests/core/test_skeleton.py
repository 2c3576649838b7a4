"""The one forward kinematics: numpy vs torch vs an analytic chain, and the default skeleton."""
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.skeleton import (
    Skeleton,
    forward_kinematics,
    forward_kinematics_torch,
    local_from_global,
)
from totalcap.sim.core.topology import TC_JOINTS, default_skeleton, tc_skeleton


def test_analytic_two_link_chain():
    # root at origin, link 1 m along x, then 0.5 m along x; rotate root 90° about z and the elbow 90° about z
    sk = Skeleton(("a", "b", "c"), np.array([-1, 0, 1]), np.array([[0, 0, 0], [1.0, 0, 0], [0.5, 0, 0]]))
    q90 = cv.axis_angle_to_quat(np.array([0, 0, 1.0]), np.array(np.pi / 2))
    lq = np.stack([q90, q90, np.array([1.0, 0, 0, 0])])[None]
    pos, gq = forward_kinematics(sk, np.zeros((1, 3)), lq)
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [0, 1, 0], [-0.5, 1, 0]], atol=1e-12)
    np.testing.assert_allclose(cv.quat_angle(gq[0, 2]), np.pi, atol=1e-12)


def test_numpy_torch_agree_and_local_inverse():
    import torch

    rng = np.random.default_rng(3)
    sk = default_skeleton(1.8)
    T = 7
    lq = cv.quat_normalize(rng.normal(size=(T, sk.num_joints, 4)))
    root = rng.normal(size=(T, 3))
    pos, gq = forward_kinematics(sk, root, lq)
    P, G = forward_kinematics_torch(sk.parents, torch.tensor(sk.offsets), torch.tensor(root),
                                    torch.tensor(cv.quat_to_mat(lq)))
    np.testing.assert_allclose(P.numpy(), pos, atol=1e-12)
    np.testing.assert_allclose(G.numpy(), cv.quat_to_mat(gq), atol=1e-12)
    back = local_from_global(sk, gq)
    assert np.all(cv.quat_angle(back, lq) < 1e-9)


def test_default_skeleton_proportions():
    for h in (1.55, 1.75, 1.95):
        sk = default_skeleton(h)
        rest = sk.rest_positions()
        assert rest[:, 2].min() == pytest.approx(0.0, abs=1e-12)          # toes on the floor
        assert rest[sk.index("Head_End"), 2] == pytest.approx(h)           # top of head at the height
        assert rest[sk.index("LeftHand"), 1] > 0 > rest[sk.index("RightHand"), 1]  # left is +Y
    t = tc_skeleton()
    assert t.names == TC_JOINTS
    np.testing.assert_allclose(t.rest_positions(), default_skeleton().rest_positions()[:21])


def test_bad_skeletons_rejected():
    with pytest.raises(ValueError, match="duplicate"):
        Skeleton(("a", "a"), np.array([-1, 0]), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="parents"):
        Skeleton(("a", "b"), np.array([-1, 1]), np.zeros((2, 3)))
