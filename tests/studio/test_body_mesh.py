"""The skinned Anny body (sim/studio/body_mesh.py) against its oracles: the skeleton it is fitted
to (forward kinematics, joint rings), the subject's mass (divergence-theorem volume), an analytic
rigid rotation, and itself (determinism)."""
from __future__ import annotations

import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.skeleton import forward_kinematics
from totalcap.sim.core.topology import TC_JOINTS, TC_PARENTS
from totalcap.sim.studio import body_mesh as bm
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, random_shape

if not bm.DEFAULT_BODY_DATA.is_file():
    pytest.skip(f"{bm.DEFAULT_BODY_DATA} is absent (build it with scripts/derive_body_model.py, "
                "which needs `pip install 'totalcap[body]'` and minutes)", allow_module_level=True)

SHAPES = ("default", "heavy_male", "tall_slim", "petite_slim")


@pytest.fixture(scope="module")
def data():
    return bm.load_body_data()


@pytest.fixture(scope="module")
def bodies(data):
    return {n: bm.fit_phenotype(SUBJECT_SHAPES[n].skeleton(), SUBJECT_SHAPES[n].mass, SUBJECT_SHAPES[n].sex)
            for n in SHAPES}


def _ring_centroids(body: bm.BodyMesh, verts: np.ndarray) -> dict[str, np.ndarray]:
    """Centroid of the vertices skinned to both a limb joint and its parent (the ring at the joint)."""
    W = body.skin_weights
    out = {}
    for j in ("LeftForeArm", "RightForeArm", "LeftHand", "RightHand", "LeftLeg", "RightLeg", "LeftFoot", "RightFoot"):
        a, b = TC_JOINTS.index(j), TC_JOINTS.index(TC_PARENTS[j])
        ring = (W[:, a] > 0.3) & (W[:, b] > 0.3)
        assert ring.sum() >= 8, j
        out[j] = verts[..., ring, :].mean(axis=-2)
    return out


def test_surface_is_closed(data):
    f = data.faces
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)  # every edge shared by exactly two triangles: watertight
    assert np.allclose(data.skin_weight.sum(1), 1.0, atol=1e-5)


def test_volume_against_mass(bodies):
    for name, body in bodies.items():
        l_per_kg = body.volume_l() / SUBJECT_SHAPES[name].mass
        assert 0.95 <= l_per_kg <= 1.05, (name, l_per_kg)


def test_volume_of_unseen_random_subjects():
    rng = np.random.default_rng(24)
    for k in range(2):
        shape = random_shape(rng, f"r{k}")
        body = bm.fit_phenotype(shape.skeleton(), shape.mass, shape.sex)
        assert 0.95 <= body.volume_l() / shape.mass <= 1.05, (shape, body.phenotype)


def test_mesh_volume_of_a_cube():
    v = np.array([[x, y, z] for x in (0, 2.0) for y in (0, 1.0) for z in (0, 0.5)])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    assert bm.mesh_volume(v, faces) == pytest.approx(1.0)


def test_rest_joints_are_the_skeletons(bodies):
    for name, body in bodies.items():
        sk = SUBJECT_SHAPES[name].skeleton()
        rest = sk.rest_positions()
        assert np.allclose(body.rest_joints, [rest[sk.index(n)] for n in TC_JOINTS])
        # the mesh spans the skeleton: head top on its end site (measured 0), each foot's sole on
        # the floor (measured 0.0 mm: the lowest vertex goes onto the plane; Anny's own heel lies
        # 13-19 mm below it) and nothing else below the ankles
        z = body.rest_vertices[:, 2]
        assert abs(z.max() - rest[sk.index("Head_End"), 2]) < 0.04, name
        for side in ("Left", "Right"):
            foot = body.skin_weights[:, [TC_JOINTS.index(f"{side}Foot"), TC_JOINTS.index(f"{side}Leg")]].sum(1) > 0.5
            assert abs(z[foot].min()) < 0.003, (name, side, z[foot].min())
        assert z.min() > -0.003, name


def test_joint_rings_follow_the_joints(bodies):
    body = bodies["default"]
    sk = body.skeleton
    rest_rings = _ring_centroids(body, body.rest_vertices)
    for j, c in rest_rings.items():  # measured: ≤ 31 mm from the joint at rest (the knee)
        assert np.linalg.norm(c - body.rest_joints[TC_JOINTS.index(j)]) < 0.065, j
    local = np.tile(np.array([1.0, 0, 0, 0]), (1, sk.num_joints, 1))
    for j, axis, ang in (("LeftForeArm", (0, 0, 1), 1.2), ("RightForeArm", (0, 0, -1), 1.2),
                         ("LeftLeg", (0, 1, 0), 1.0), ("RightLeg", (0, 1, 0), 1.0), ("LeftUpLeg", (0, 1, 0), -0.5)):
        local[0, sk.index(j)] = cv.axis_angle_to_quat(np.array(axis, float), ang)
    root = sk.rest_positions()[None, 0] + [[0.3, -0.2, 0.0]]
    pos, gq = forward_kinematics(sk, root, local)
    verts = body.pose(gq, root)
    joints = body.joint_positions(gq, root)
    assert np.allclose(joints, pos[:, [sk.index(n) for n in TC_JOINTS]], atol=1e-9)
    for j, c in _ring_centroids(body, verts).items():
        d_rest = np.linalg.norm(rest_rings[j] - body.rest_joints[TC_JOINTS.index(j)])
        d_posed = np.linalg.norm(c[0] - joints[0, TC_JOINTS.index(j)])
        # measured: the ring-to-joint distance changes by ≤ 3.4 mm with the elbows and knees bent
        assert d_posed < 0.065 and abs(d_posed - d_rest) < 0.008, (j, d_rest, d_posed)


def test_identity_pose_is_the_rest_mesh(bodies):
    body = bodies["default"]
    sk = body.skeleton
    q = np.tile(np.array([1.0, 0, 0, 0]), (2, sk.num_joints, 1))
    root = np.tile(sk.rest_positions()[0], (2, 1)) + [[0, 0, 0], [1.0, 2.0, 0.0]]
    v = body.pose(q, root)
    assert np.allclose(v[0], body.rest_vertices, atol=1e-12)
    assert np.allclose(v[1], body.rest_vertices + [1.0, 2.0, 0.0], atol=1e-12)


def test_lbs_single_bone_rotated_90_degrees(bodies):
    body = bodies["default"]
    sk = body.skeleton
    R = cv.rot_z(np.pi / 2)
    qR = cv.mat_to_quat(R)
    gq = np.tile(np.array([1.0, 0, 0, 0]), (1, sk.num_joints, 1))
    sub = ["LeftForeArm", "LeftHand", "LeftHand_End"]  # the forearm's subtree turns rigidly
    for n in sub:
        gq[0, sk.index(n)] = qR
    root = sk.rest_positions()[None, 0]
    v = body.pose(gq, root)[0]
    W = body.skin_weights
    on = W[:, TC_JOINTS.index("LeftForeArm")] + W[:, TC_JOINTS.index("LeftHand")]
    elbow = body.rest_joints[TC_JOINTS.index("LeftForeArm")]
    rigid = on > 1 - 1e-6
    off = on < 1e-9
    assert rigid.sum() > 200 and off.sum() > 5000
    assert np.allclose(v[rigid], elbow + (body.rest_vertices[rigid] - elbow) @ R.T, atol=1e-9)
    assert np.allclose(v[off], body.rest_vertices[off], atol=1e-12)


def test_blend_weights_of_the_mean_adult(data):
    w = bm.phenotype_blend_weights(data, bm.ADULT_DEFAULT)
    assert w.shape == (len(data.mask),) and np.all(w >= 0) and np.all(w <= 1)
    with pytest.raises(KeyError, match="unknown phenotype"):
        bm.phenotype_blend_weights(data, {"shoe_size": 0.5})


def test_fit_is_deterministic(bodies):
    s = SUBJECT_SHAPES["heavy_male"]
    again = bm.fit_phenotype(s.skeleton(), s.mass, s.sex)
    first = bodies["heavy_male"]
    assert again.phenotype == first.phenotype
    assert np.array_equal(again.rest_vertices, first.rest_vertices)
    sk = again.skeleton
    gq = np.tile(cv.axis_angle_to_quat(np.array([0.0, 0, 1]), 0.3), (3, sk.num_joints, 1))
    root = np.zeros((3, 3))
    assert np.array_equal(again.pose(gq, root), first.pose(gq, root))


def test_pose_checks_shapes(bodies):
    body = bodies["default"]
    with pytest.raises(ValueError, match="global_quat"):
        body.pose(np.zeros((2, 21, 4)), np.zeros((2, 3)))
