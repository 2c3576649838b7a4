"""The humanoid builder against MuJoCo's own kinematics and sensors and the skeleton FK."""
import mujoco
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import look_at
from totalcap.sim.studio.humanoid import (
    MAGNETIC_FIELD,
    MASS_FRACTIONS,
    SUBJECT_SHAPES,
    BodyShape,
    ImuMount,
    build_humanoid,
    compile_humanoid,
    default_humanoid,
    default_imu_mounts,
    default_model_xml,
    load_default_model,
    random_shape,
    DEFAULT_MODEL_PATH,
)
from totalcap.sim.studio.joint_limits import ball_range
from totalcap.sim.studio.playback import geom_lowest_z
from totalcap.sim.studio.rig import default_rig
from totalcap.sim.core.skeleton import forward_kinematics
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS


@pytest.fixture(scope="module")
def default():
    return compile_humanoid()


def _rest(h):
    d = mujoco.MjData(h.model)
    mujoco.mj_kinematics(h.model, d)
    return d


def test_structure_and_names(default):
    m = default.model
    assert set(default.body_ids) == set(TC_JOINTS)
    for j in TC_JOINTS:
        assert m.body(j).id == default.body_ids[j]
    assert m.joint("root").type == mujoco.mjtJoint.mjJNT_FREE
    assert m.body(m.joint("root").bodyid[0]).name == "Hips"
    for j in TC_JOINTS[1:]:
        jt = m.joint(j)
        assert jt.type == mujoco.mjtJoint.mjJNT_BALL and m.body(jt.bodyid[0]).name == j
        assert jt.range[1] == pytest.approx(ball_range(j), abs=1e-12) and m.jnt_limited[jt.id]
    assert m.nq == 7 + 4 * 20 and m.nv == 6 + 3 * 20
    # body pos = skeleton offsets, bodies world-aligned
    sk = default.skeleton
    for j in TC_JOINTS[1:]:
        np.testing.assert_allclose(m.body(j).pos, sk.offsets[sk.index(j)], atol=1e-12)
        np.testing.assert_allclose(m.body(j).quat, [1, 0, 0, 0], atol=1e-12)
    for s in TC_SENSORS:
        site = m.site(f"imu_{s}")
        assert site.id == default.site_ids[s]
        assert m.body(site.bodyid[0]).name == SENSOR_BONE[s]
        for k, dim in (("acc", 3), ("gyro", 3), ("quat", 4), ("mag", 3)):
            sen = m.sensor(f"{s}_{k}")
            sl = default.sensor_adr[(s, k)]
            assert sl.stop - sl.start == dim == sen.dim[0] and sen.objid[0] == site.id
    assert m.nsensor == 4 * 13


@pytest.mark.parametrize("name", sorted(SUBJECT_SHAPES))
def test_rest_pose_matches_fk_and_mass(name):
    shape = SUBJECT_SHAPES[name]
    h = compile_humanoid(shape, floor=False)
    d = _rest(h)
    sk = h.skeleton
    pos, _ = forward_kinematics(sk, sk.offsets[:1], np.tile([1.0, 0, 0, 0], (1, sk.num_joints, 1)))
    for j in TC_JOINTS:
        np.testing.assert_allclose(d.xpos[h.body_ids[j]], pos[0, sk.index(j)], atol=1e-9)
    for e in sk.end_sites:
        np.testing.assert_allclose(d.site_xpos[h.model.site(e).id], pos[0, sk.index(e)], atol=1e-9)
    # total mass and de Leva fractions (thigh, shank, foot, upper arm, head+neck)
    m = h.model
    assert m.body_mass.sum() == pytest.approx(shape.mass, rel=1e-9)
    frac = MASS_FRACTIONS[shape.sex]
    tot = 100.0 if shape.sex == "male" else 99.99
    for body, seg in (("LeftUpLeg", "thigh"), ("RightLeg", "shank"), ("LeftFoot", "foot"), ("RightArm", "upper_arm")):
        assert m.body(body).mass[0] / shape.mass == pytest.approx(frac[seg] / tot, rel=1e-3)
    head = m.body("Head").mass[0] + m.body("Neck").mass[0]
    assert head / shape.mass == pytest.approx(frac["head"] / tot, rel=1e-3)
    # inertias from the geoms: positive, satisfy the triangle inequality
    I = m.body_inertia[1:]
    assert np.all(I > 0)
    assert np.all(I.sum(1) - 2 * I.max(1) >= -1e-12)
    # the feet stand on z = 0 and nothing else is below the floor at rest
    low = geom_lowest_z(m, d, h.body_geom_ids)
    feet = [m.body("LeftFoot").geomadr[0], m.body("RightFoot").geomadr[0]]
    # (mesh vertices are float32 in MuJoCo: 1e-6 m)
    np.testing.assert_allclose(low[[h.body_geom_ids.index(g) for g in feet]], 0.0, atol=1e-6)
    assert low.min() > -1e-6
    for side in ("Left", "Right"):
        for k in ("heel", "toe"):
            assert abs(d.site_xpos[m.site(f"{side}Foot_{k}").id][2]) < 1e-12


def test_shapes_vary():
    shapes = list(SUBJECT_SHAPES.values())
    assert len(shapes) >= 5
    hs = [s.height for s in shapes]
    assert min(hs) <= 1.56 and max(hs) >= 1.94 and all(1.55 <= h <= 1.95 for h in hs)
    bmi = [s.mass / s.height**2 for s in shapes]
    assert min(bmi) < 20 and max(bmi) > 30
    slim = compile_humanoid(SUBJECT_SHAPES["petite_slim"], floor=False).model
    heavy = compile_humanoid(SUBJECT_SHAPES["heavy_male"], floor=False).model
    def thickness(m, seg):        # capsule radius, or the trunk mesh's half width at rest (world y)
        g = m.body(seg).geomadr[0]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            d = mujoco.MjData(m)
            mujoco.mj_kinematics(m, d)
            a, n = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
            world = m.mesh_vert[a:a + n] @ d.geom_xmat[g].reshape(3, 3).T
            return np.ptp(world[:, 1]) / 2
        return m.geom_size[g][0]
    for seg in ("LeftUpLeg", "RightArm", "Spine2"):
        rs = thickness(slim, seg) / SUBJECT_SHAPES["petite_slim"].height
        rh = thickness(heavy, seg) / SUBJECT_SHAPES["heavy_male"].height
        assert rh > 1.25 * rs, seg


def test_random_shape_deterministic_and_valid():
    a = random_shape(np.random.default_rng(7))
    b = random_shape(np.random.default_rng(7))
    assert a == b
    shapes = [random_shape(np.random.default_rng(s)) for s in range(20)]
    assert len({s.height for s in shapes}) == 20
    for s in shapes:
        assert 1.55 <= s.height <= 1.95 and 18 <= s.mass / s.height**2 <= 33
    h = compile_humanoid(shapes[3], floor=False)
    assert h.model.body_mass.sum() == pytest.approx(shapes[3].mass)


def test_bad_shape_and_skeleton():
    with pytest.raises(ValueError, match="height"):
        BodyShape(height=4.0)
    with pytest.raises(ValueError, match="girth_legs"):
        BodyShape(girth_legs=0.1)
    with pytest.raises(ValueError, match="proportions"):
        BodyShape(proportions={"tail": 0.1})
    sk = BodyShape().skeleton()
    with pytest.raises(ValueError, match="LeftHand"):
        build_humanoid(skeleton=sk.subset([n for n in sk.names if n not in ("LeftHand", "LeftHand_End")]))
    with pytest.raises(ValueError, match="unknown IMU"):
        build_humanoid(imu_mounts={"Tail": ImuMount(np.zeros(3), [1, 0, 0, 0])})


def _inside(m, g, p_world, d):
    """Signed 'inside' test of a world point for capsule / ellipsoid / box geoms."""
    c = d.geom_xpos[g]
    R = d.geom_xmat[g].reshape(3, 3)
    q = R.T @ (p_world - c)
    s = m.geom_size[g]
    t = m.geom_type[g]
    if t == mujoco.mjtGeom.mjGEOM_CAPSULE:
        z = np.clip(q[2], -s[1], s[1])
        return np.linalg.norm(q - [0, 0, z]) - s[0]
    if t == mujoco.mjtGeom.mjGEOM_ELLIPSOID:
        return np.sqrt(np.sum((q / s) ** 2)) - 1.0
    if t == mujoco.mjtGeom.mjGEOM_MESH:          # convex hull: largest signed face distance
        a, n = m.mesh_vertadr[m.geom_dataid[g]], m.mesh_vertnum[m.geom_dataid[g]]
        hull = ConvexHull(m.mesh_vert[a:a + n].astype(float))
        return np.max(hull.equations[:, :3] @ q + hull.equations[:, 3])
    return np.max(np.abs(q) / s[:3]) - 1.0


def test_imu_sites_on_skin_not_bone_aligned(default):
    m = default.model
    d = _rest(default)
    for s in TC_SENSORS:
        sid = default.site_ids[s]
        g = m.body(SENSOR_BONE[s]).geomadr[0]
        p = d.site_xpos[sid]
        z = d.site_xmat[sid].reshape(3, 3)[:, 2]
        assert abs(_inside(m, g, p, d)) < 1e-6, s           # on the surface
        assert _inside(m, g, p + 0.01 * z, d) > 0 > _inside(m, g, p - 0.01 * z, d), s   # z points out of the skin
        ang = cv.quat_angle(m.site_quat[sid])
        assert ang > np.deg2rad(15), s                     # the sensor frame is not the bone frame
    # left/right mirror: same height, opposite y
    for a, b in (("L_UpLeg", "R_UpLeg"), ("L_LowArm", "R_LowArm"), ("L_Foot", "R_Foot")):
        pa, pb = default.imu_mounts[a].pos, default.imu_mounts[b].pos
        np.testing.assert_allclose(pa * [1, -1, 1], pb, atol=1e-12)


def test_sensor_readout_oracles(default):
    """framequat = bone global ⊗ mount; magnetometer = site-frame field; field inclination 66°."""
    m = default.model
    rng = np.random.default_rng(3)
    d = mujoco.MjData(m)
    d.qpos[:] = m.qpos0
    for j in range(m.njnt):
        a = m.jnt_qposadr[j] + (3 if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE else 0)
        d.qpos[a:a + 4] = cv.rotvec_to_quat(rng.normal(0, 0.5, 3))
    mujoco.mj_forward(m, d)
    B = np.asarray(MAGNETIC_FIELD)
    assert np.degrees(np.arctan2(-B[2], np.hypot(B[0], B[1]))) == pytest.approx(66.3, abs=0.1)
    np.testing.assert_allclose(m.opt.magnetic, B)
    for s in TC_SENSORS:
        q = default.sensor(d, s, "quat")
        gb = d.xquat[default.body_ids[SENSOR_BONE[s]]]
        expect = cv.quat_mul(gb, default.imu_mounts[s].quat)
        assert cv.quat_angle(q, expect) < 1e-9
        R = cv.quat_to_mat(q)
        np.testing.assert_allclose(default.sensor(d, s, "mag"), R.T @ B, atol=1e-15)


def test_contacts_floor_only():
    h = compile_humanoid()
    m = h.model
    d = mujoco.MjData(m)
    d.qpos[2] -= 0.01           # sink 1 cm: the feet (only) touch the floor
    mujoco.mj_forward(m, d)
    floor = m.geom("floor").id
    assert d.ncon > 0
    for c in d.contact[:d.ncon]:
        other = c.geom2 if c.geom1 == floor else c.geom1
        assert floor in (c.geom1, c.geom2)
        assert m.body(m.geom_bodyid[other]).name in ("LeftFoot", "RightFoot")
    assert floor not in h.body_geom_ids and len(h.body_geom_ids) == 21


def test_imu_mount_override_and_cameras():
    cams = [look_at("side", (0, -4, 1), (0, 0, 1), 1000, 700, 900.0),
            look_at("top", (0, 0.01, 5), (0, 0, 0), 320, 240, 300.0)]
    mount = ImuMount((0.01, 0.02, -0.1), cv.rotvec_to_quat(np.array([0.1, 0.2, 0.3])))
    h = compile_humanoid(cameras=cams, imu_mounts={"L_UpLeg": mount})
    m = h.model
    sid = h.site_ids["L_UpLeg"]
    np.testing.assert_allclose(m.site_pos[sid], mount.pos, atol=1e-12)
    assert cv.quat_angle(m.site_quat[sid], mount.quat) < 1e-9
    assert h.camera_names == ("side", "top")
    assert m.vis.global_.offwidth >= 1000 and m.vis.global_.offheight >= 700
    # the others keep their defaults
    default = default_imu_mounts()
    np.testing.assert_allclose(m.site_pos[h.site_ids["R_UpLeg"]], default["R_UpLeg"].pos, atol=1e-12)


def test_shipped_model_is_fresh():
    """The shipped XML equals a fresh build: regenerate with ``python -m totalcap.sim.studio.build_humanoid``."""
    assert DEFAULT_MODEL_PATH.read_text() == default_model_xml()
    m = load_default_model()
    fresh = compile_humanoid(cameras=None).model
    assert m.nbody == fresh.nbody and m.nsensor == fresh.nsensor and m.nsite == fresh.nsite
    np.testing.assert_allclose(m.body_pos, fresh.body_pos, atol=1e-6)
    np.testing.assert_allclose(m.body_mass, fresh.body_mass, rtol=1e-5)
    assert [m.camera(i).name for i in range(m.ncam)] == [c.name for c in default_rig()]
    h = default_humanoid()
    assert h.camera_names == tuple(c.name for c in default_rig()) and h.model.ncam == 8
    assert set(h.site_ids) == set(TC_SENSORS) and len(h.body_geom_ids) == 21
