"""IMU sites on the mesh skin and segment inertials from the mesh (sim/studio/body_physics.py).

Oracles: closed forms of a rotated box and a sphere; the generalized winding number (solid
angles) of the mesh; the divergence-theorem centroid of the mesh; MuJoCo's own masses, subtree
centre of mass and accelerometers; de Leva (1996) Table 4 segment mass fractions (loose).
About 60-80 s on the shared host: ``python -m pytest -q tests/studio/test_body_physics.py``; the physics
walk is ``-m slow`` (45 s).
"""
import mujoco
import numpy as np
import pytest

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.topology import SENSOR_BONE, TC_SENSORS
from totalcap.sim.studio import body_physics as bp
from totalcap.sim.studio.body_mesh import fit_phenotype, mesh_volume
from totalcap.sim.studio.humanoid import (
    MASS_FRACTIONS,
    SUBJECT_SHAPES,
    _BODY_SEGMENT,
    build_humanoid,
    compile_humanoid,
    default_imu_mounts,
)
from totalcap.sim.studio.playback import iter_playback
from totalcap.sim.studio.motions.walking import walking

SHAPES = ("default", "heavy_female")


@pytest.fixture(scope="module")
def subjects():
    out = {}
    for name in SHAPES:
        shape = SUBJECT_SHAPES[name]
        skel = shape.skeleton()
        body = fit_phenotype(skel, shape.mass, shape.sex)
        out[name] = (shape, skel, body, bp.humanoid_overrides(body, shape, skel))
    return out


def _box_mesh(size, R, centre):
    """A closed, outward-oriented box (12 triangles) of edge lengths ``size``, rotated by ``R``."""
    c = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float) * 0.5 * np.asarray(size)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    faces = np.array([t for a, b, c_, d in quads for t in ((a, b, c_), (a, c_, d))])
    v = c @ R.T + centre
    if mesh_volume(v, faces) < 0:
        faces = faces[:, ::-1]
    return v, faces


def _icosphere(r, levels):
    t = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    verts = list(v / np.linalg.norm(v, axis=1, keepdims=True))
    for _ in range(levels):
        mid, nf = {}, []
        for tri in f:
            m = []
            for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
                key = (min(a, b), max(a, b))
                if key not in mid:
                    p = verts[a] + verts[b]
                    verts.append(p / np.linalg.norm(p))
                    mid[key] = len(verts) - 1
                m.append(mid[key])
            nf += [[tri[0], m[0], m[2]], [tri[1], m[1], m[0]], [tri[2], m[2], m[1]], m]
        f = np.array(nf)
    return r * np.array(verts), f


def _winding(v, faces, pts):
    """Generalized winding number (sum of solid angles / 4π, Van Oosterom & Strackee)."""
    out = []
    for chunk in np.array_split(pts, max(1, len(pts) // 200)):
        a, b, c = (v[faces[:, k]][None] - chunk[:, None] for k in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=2) for x in (a, b, c))
        num = np.einsum("pfc,pfc->pf", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("pfc,pfc->pf", a, b) * lc + np.einsum("pfc,pfc->pf", b, c) * la \
            + np.einsum("pfc,pfc->pf", c, a) * lb
        out.append(2 * np.arctan2(num, den).sum(axis=1) / (4 * np.pi))
    return np.concatenate(out)


def _full(I):
    return np.array([[I[0], I[3], I[4]], [I[3], I[1], I[5]], [I[4], I[5], I[2]]])


def test_voxelize_rotated_box_against_closed_form():
    size = np.array([0.31, 0.17, 0.113])
    R = cv.quat_to_mat(cv.quat_normalize(np.array([0.9, 0.2, -0.3, 0.25])))
    centre = np.array([0.0123, -0.047, 0.2031])
    v, f = _box_mesh(size, R, centre)
    h = 0.005
    cells = bp.voxelize(v, f, h)
    vol = np.prod(size)
    assert abs(len(cells) * h ** 3 / vol - 1) < 0.002               # measured 0.007 %
    com, I = bp.point_inertial(cells, 1.0, h)
    np.testing.assert_allclose(com, centre, atol=1e-4)             # m; measured 0.009 mm
    I_true = R @ np.diag([size[1] ** 2 + size[2] ** 2, size[0] ** 2 + size[2] ** 2,
                          size[0] ** 2 + size[1] ** 2]) / 12.0 @ R.T
    np.testing.assert_allclose(_full(I), I_true, atol=0.005 * np.abs(I_true).max())  # measured 0.06 %


def test_voxelize_sphere_against_closed_form():
    r = 0.1
    v, f = _icosphere(r, 3)
    v = v + [0.31, 0.0, 1.0]
    h = 0.004
    cells = bp.voxelize(v, f, h)
    assert abs(len(cells) * h ** 3 / mesh_volume(v, f) - 1) < 0.003  # the polyhedron's volume; measured 0.11 %
    assert abs(len(cells) * h ** 3 / (4 / 3 * np.pi * r ** 3) - 1) < 0.015  # the sphere's (1280 faces): -0.75 %
    com, I = bp.point_inertial(cells, 1.0, h)
    np.testing.assert_allclose(com, [0.31, 0.0, 1.0], atol=5e-4)
    np.testing.assert_allclose(_full(I), np.eye(3) * 0.4 * r * r, atol=0.015 * 0.4 * r * r)   # measured 0.5 %


def test_voxelize_matches_the_winding_number_of_the_body(subjects):
    _, _, body, _ = subjects["default"]
    v, f = body.rest_vertices, body.faces
    h = 0.02
    cells = {tuple(np.round(c / h - 0.5).astype(int)) for c in bp.voxelize(v, f, h)}
    rng = np.random.default_rng(0)
    lo, hi = np.floor(v.min(0) / h), np.ceil(v.max(0) / h)
    ijk = rng.integers(lo, hi, size=(1500, 3))
    wn = _winding(v, f, (ijk + 0.5) * h)
    inside = np.array([tuple(k) in cells for k in ijk])
    assert inside.sum() > 50
    assert np.mean(inside == (wn > 0.5)) > 0.99                       # measured 1.0 (91 inside)


def test_model_mass_and_com_are_the_mesh_s(subjects):
    for name, (shape, skel, body, ov) in subjects.items():
        hum = compile_humanoid(shape, skeleton=skel, **ov)
        m = hum.model
        assert abs(m.body_mass.sum() - shape.mass) < 1e-9
        d = mujoco.MjData(m)
        mujoco.mj_forward(m, d)
        v, fc = body.rest_vertices, body.faces
        a, b, c = v[fc[:, 0]], v[fc[:, 1]], v[fc[:, 2]]
        vol = np.einsum("fc,fc->f", a, np.cross(b, c)) / 6.0
        centroid = ((a + b + c) / 4.0 * vol[:, None]).sum(0) / vol.sum()
        root = hum.body_ids["Hips"]
        assert np.linalg.norm(d.subtree_com[root] - centroid) < 0.003, name    # m; measured <= 1.3 mm
        # each body carries the given inertial (MuJoCo diagonalises it: rotate back)
        for j, (mass, com, full) in ov["inertials"].items():
            i = hum.body_ids[j]
            assert m.body_mass[i] == pytest.approx(mass)
            np.testing.assert_allclose(m.body_ipos[i], com, atol=1e-9)
            R = cv.quat_to_mat(m.body_iquat[i])
            np.testing.assert_allclose(R @ np.diag(m.body_inertia[i]) @ R.T, _full(full), atol=1e-9)


def test_segment_fractions_are_plausible_against_de_leva(subjects):
    """Group masses within 0.4-2.5 x de Leva (1996) Table 4 (measured 0.54-1.67 over six shapes:
    Anny's T-pose upper arm holds the deltoid, 4.5 % of the mass against 2.7 %; heavy subjects'
    feet 0.54-0.7 x), the trunk 0.95-1.4 x (measured 1.07-1.20)."""
    for name, (shape, _, _, ov) in subjects.items():
        frac = MASS_FRACTIONS[shape.sex]
        total = sum(frac.values()) + sum(frac[k] for k in ("upper_arm", "forearm", "hand", "thigh", "shank", "foot"))
        got = {}                                   # fraction of the body mass; limbs: one side's
        for j, (mass, _, _) in ov["inertials"].items():
            seg = _BODY_SEGMENT[j][0]
            one_side = j.startswith(("Left", "Right")) and seg != "upper_trunk"   # shoulders: trunk
            got[seg] = got.get(seg, 0.0) + mass / shape.mass * (0.5 if one_side else 1.0)
        for seg, pct in frac.items():
            ratio = got[seg] / (pct / total)
            assert 0.4 < ratio < 2.5, (name, seg, ratio)
        trunk = sum(got[s] for s in ("lower_trunk", "middle_trunk", "upper_trunk"))
        deleva = sum(frac[s] for s in ("lower_trunk", "middle_trunk", "upper_trunk")) / total
        assert 0.95 < trunk / deleva < 1.4, name    # de Leva's subjects were lean athletes


def test_sites_lie_on_the_skin_with_the_surface_normal(subjects):
    for name, (shape, skel, body, ov) in subjects.items():
        _assert_on_the_skin(name, shape, skel, body, ov["imu_mounts"])


@pytest.mark.parametrize("seed, index", [(0, 63), (1, 65)])
def test_a_normal_through_the_midline_still_meets_the_skin(seed, index):
    # S63 of seed 0 (1.83 m, 107 kg): the pelvis sensor's normal line passes through the gluteal
    # cleft, outside the body, so a ray from that line's point nearest the hips axis meets nothing
    # (cast from the bone's axis instead); S65 of seed 1 (1.87 m, 81 kg): the ray along the mesh's
    # midline slips through a seam of edges by rounding, from either start (cast again with the
    # seam tolerance). Before, both raised "its normal from the Hips axis does not meet the mesh".
    from totalcap.sim.studio.generate import GenerateConfig
    from totalcap.sim.studio.subject_body import subject_body, subject_shape

    cfg = GenerateConfig(motions=("procedural",), out="unused", subjects=1, first_subject=index, seed=seed)
    shape, body = subject_shape(cfg, index), subject_body(cfg, index)
    mounts = bp.skin_imu_mounts(body, shape, body.skeleton)
    assert set(mounts) == set(TC_SENSORS)
    _assert_on_the_skin(f"S{index}", shape, body.skeleton, body, mounts)


def _assert_on_the_skin(name, shape, skel, body, mounts):
    rest = skel.rest_positions()
    v, f = body.rest_vertices, body.faces
    a, e1, e2 = v[f[:, 0]], v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]
    area_n = np.cross(e1, e2)
    fn = area_n / np.linalg.norm(area_n, axis=1, keepdims=True)
    centroid = v[f].mean(axis=1)
    old = default_imu_mounts(shape, skel)
    for s, m in mounts.items():
        p = rest[skel.index(SENSOR_BONE[s])] + m.pos
        R = cv.quat_to_mat(m.quat)
        # distance to the triangles whose interior p projects into
        dist = np.einsum("fc,fc->f", p - a, fn)
        q = p - dist[:, None] * fn - a
        G = np.stack([np.einsum("fc,fc->f", e1, e1), np.einsum("fc,fc->f", e1, e2),
                      np.einsum("fc,fc->f", e2, e2)], 1)
        r1, r2 = np.einsum("fc,fc->f", q, e1), np.einsum("fc,fc->f", q, e2)
        det = G[:, 0] * G[:, 2] - G[:, 1] ** 2
        u, w = (G[:, 2] * r1 - G[:, 1] * r2) / det, (G[:, 0] * r2 - G[:, 1] * r1) / det
        inside = (u >= -1e-6) & (w >= -1e-6) & (u + w <= 1 + 1e-6)
        k = np.flatnonzero(inside)[np.argmin(np.abs(dist[inside]))]
        assert abs(dist[k]) < 1e-3, (name, s, dist[k])               # m: on the skin (measured 2e-16)
        # z: the skin's normal under the sensor (area-weighted over the faces within its 25 mm
        # half length; a single face may lean 75 degrees at a crease such as the sacral one)
        near = np.linalg.norm(centroid - p, axis=1) < 0.025
        n = area_n[near].sum(0)
        cos = float(R[:, 2] @ n / np.linalg.norm(n))
        assert cos > np.cos(np.deg2rad(20)), (name, s, np.rad2deg(np.arccos(cos)))   # measured <= 9.2 deg
        wn = _winding(v, f, np.array([p + 0.002 * R[:, 2], p - 0.002 * R[:, 2]]))
        assert wn[0] < 0.5 < wn[1], (name, s, wn)                   # z points out of the body
        # x: the capsule mount's x (along the segment) made orthogonal to the new z
        x0 = cv.quat_to_mat(old[s].quat)[:, 0]
        x0 = x0 - R[:, 2] * (x0 @ R[:, 2])
        np.testing.assert_allclose(R[:, 0], x0 / np.linalg.norm(x0), atol=1e-9)


def test_accelerometers_read_gravity_at_rest_on_every_sensor(subjects):
    shape, skel, _, ov = subjects["heavy_female"]
    hum = compile_humanoid(shape, skeleton=skel, **ov)
    d = mujoco.MjData(hum.model)
    d.qacc[:] = 0.0                       # held at rest (as the kinematic playback holds it)
    mujoco.mj_inverse(hum.model, d)
    for s in TC_SENSORS:
        acc = hum.sensor(d, s, "acc")
        R = cv.quat_to_mat(hum.sensor(d, s, "quat"))
        np.testing.assert_allclose(R @ acc, [0, 0, 9.81], atol=0.01)    # m/s², world frame


def test_kinematic_playback_with_mesh_mounts_runs(subjects):
    shape, skel, _, ov = subjects["default"]
    hum = compile_humanoid(shape, skeleton=skel, **ov)
    motion = walking(skel, np.random.default_rng(0), seconds=7.0, stops=False).slice(150, 210)   # 1 s, steady
    assert np.linalg.norm(motion.root_pos[-1, :2] - motion.root_pos[0, :2]) > 0.5                 # m: it walks
    acc = []
    for i, d in iter_playback(hum, motion):
        acc.append([hum.sensor(d, s, "acc") for s in TC_SENSORS])
    acc = np.array(acc)
    assert acc.shape == (motion.num_frames, 13, 3) and np.all(np.isfinite(acc))
    assert 5.0 < np.median(np.linalg.norm(acc, axis=2)) < 15.0          # walking: about 1 g
    assert np.max(np.std(np.linalg.norm(acc, axis=2), axis=0)) > 1.0    # m/s²: the sensors feel the gait


def test_default_model_is_unchanged_without_inertials():
    shape = SUBJECT_SHAPES["default"]
    assert build_humanoid(shape, inertials=None).to_xml() == build_humanoid(shape).to_xml()
    m = compile_humanoid(shape).model
    assert abs(m.body_mass.sum() - shape.mass) < 1e-9


def test_bad_inertials_are_refused(subjects):
    shape, skel, _, ov = subjects["default"]
    partial = dict(ov["inertials"])
    partial.pop("Head")
    with pytest.raises(ValueError, match="Head"):
        build_humanoid(shape, skeleton=skel, inertials=partial)
    with pytest.raises(ValueError, match="inertials"):
        build_humanoid(shape, skeleton=skel, inertials={**ov["inertials"], "Head": (0.0, np.zeros(3), np.zeros(6))})


def test_overrides_without_inertials_keep_the_capsule_masses(subjects):
    shape, skel, body, ov = subjects["default"]
    light = bp.humanoid_overrides(body, shape, skel, inertials=False)
    assert set(light) == {"imu_mounts"}
    m = compile_humanoid(shape, skeleton=skel, **light).model
    np.testing.assert_array_equal(m.body_mass, compile_humanoid(shape, skeleton=skel).model.body_mass)


def test_a_body_fitted_to_another_skeleton_is_refused(subjects):
    shape, _, body, _ = subjects["default"]
    other = SUBJECT_SHAPES["tall_slim"]
    with pytest.raises(ValueError, match="another skeleton"):
        bp.skin_imu_mounts(body, other, other.skeleton())


@pytest.mark.slow
def test_physics_walking_with_mesh_inertials_does_not_fall(subjects):
    """Steady procedural walking (2 s) under physics with the mesh's masses and skin IMUs."""
    from totalcap.sim.studio.physics import physics_report

    shape, skel, _, ov = subjects["heavy_female"]
    hum = compile_humanoid(shape, skeleton=skel, **ov)
    motion = walking(skel, np.random.default_rng(0), seconds=7.0, stops=False).slice(150, 270)
    rep = physics_report(hum, motion)
    assert "error" not in rep and not rep["fell"]
    assert rep["tracking_error_mm"] < 5.0                  # mm, mean over joints and frames
    assert rep["ground_penetration_max_mm"] < 10.0
