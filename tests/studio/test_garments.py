"""The garment layer (sim/studio/garments.py) against its oracles: the naked body's silhouette
(containment), point-to-triangle distances (thickness), an analytic sphere (offset), a damped
spring's steady state (the skirt's lag), the spec's JSON round trip and itself (determinism)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import ndimage

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import look_at
from totalcap.sim.core.topology import TC_JOINTS
from totalcap.sim.studio import body_mesh as bm
from totalcap.sim.studio import garments as gm
from totalcap.sim.studio.humanoid import SUBJECT_SHAPES, BodyShape, random_shape
from totalcap.sim.studio.mesh_render import rasterize_silhouette
from totalcap.sim.studio.rig import default_rig
from tests.studio.test_mesh_render import ray_cast

if not bm.DEFAULT_BODY_DATA.is_file():
    pytest.skip(f"{bm.DEFAULT_BODY_DATA} is absent (build it with scripts/derive_body_model.py)",
                allow_module_level=True)

FPS = 60.0


@pytest.fixture(scope="module")
def body():
    s = SUBJECT_SHAPES["average_female"]
    return bm.fit_phenotype(s.skeleton(), s.mass, s.sex)


def rest_frame(body):
    sk = body.skeleton
    return np.tile([1.0, 0.0, 0.0, 0.0], (sk.num_joints, 1)), sk.rest_positions()[0].copy()


def bent_frame(body, yaw: float = 0.6):
    """Global rotations of a non-trivial pose: arms down and forward, one hip and knee flexed,
    the whole body turned by ``yaw`` about Z; and the posed vertices."""
    sk = body.skeleton
    q = np.tile([1.0, 0.0, 0.0, 0.0], (sk.num_joints, 1))
    turn = cv.axis_angle_to_quat(np.array([0.0, 0.0, 1.0]), yaw)
    local = {"LeftArm": ([1.0, 0, 0], 1.2), "RightArm": ([1.0, 0, 0], -1.0), "LeftForeArm": ([0, 0, 1.0], 0.9),
             "LeftUpLeg": ([0, 1.0, 0], -0.8), "LeftLeg": ([0, 1.0, 0], 1.4), "Spine2": ([0, 1.0, 0], 0.2)}
    for j, name in enumerate(sk.names):  # global = turn · (product of the chain's local turns)
        p = sk.parents[j]
        own = np.array([1.0, 0, 0, 0])
        if name in local:
            own = cv.axis_angle_to_quat(np.array(local[name][0]), local[name][1])
        q[j] = cv.quat_mul(turn if p < 0 else q[p], own)
    root = sk.rest_positions()[0] + np.array([0.3, -0.2, 0.0])
    return q, root, body.pose(q[None], root[None])[0]


def union(cam, surfaces) -> np.ndarray:
    m = np.zeros((cam.height, cam.width), bool)
    for v, f, two_sided in surfaces:
        assert two_sided is False  # every surface the layer makes is closed
        m |= rasterize_silhouette(cam, v, f)
    return m


def cameras(centre, n: int = 3, size=(240, 320)):
    c = np.asarray(centre, float)
    out = []
    for k in range(n):
        a = 2 * np.pi * k / n + 0.3
        eye = (c[0] + 3.2 * np.cos(a), c[1] + 3.2 * np.sin(a), 1.6 + 0.4 * k)
        out.append(look_at(f"c{k}", eye, (c[0], c[1], 0.9), size[0], size[1], 300.0))
    return out


def point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance from the point ``p (3,)`` to each triangle ``a, b, c (F, 3)`` (Ericson's
    closest-point regions, vectorized)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("fc,fc->f", ab, ap), np.einsum("fc,fc->f", ac, ap)
    bp, cp = p - b, p - c
    d3, d4 = np.einsum("fc,fc->f", ab, bp), np.einsum("fc,fc->f", ac, bp)
    d5, d6 = np.einsum("fc,fc->f", ab, cp), np.einsum("fc,fc->f", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v_in, w_in = vb / denom, vc / denom
        q = a + ab * v_in[:, None] + ac * w_in[:, None]                          # interior
        t_ab = d1 / (d1 - d3)
        q = np.where(((vc <= 0) & (d1 >= 0) & (d3 <= 0))[:, None], a + t_ab[:, None] * ab, q)
        t_ac = d2 / (d2 - d6)
        q = np.where(((vb <= 0) & (d2 >= 0) & (d6 <= 0))[:, None], a + t_ac[:, None] * ac, q)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        q = np.where(((va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0))[:, None], b + t_bc[:, None] * (c - b), q)
    q = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, q)
    q = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, q)
    q = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, q)
    return np.linalg.norm(p - q, axis=1)


def test_point_triangle_distance_oracle():
    a, b, c = np.array([[0.0, 0, 0]]), np.array([[1.0, 0, 0]]), np.array([[0.0, 1, 0]])
    for p, d in (([0.2, 0.2, 0.5], 0.5), ([-1.0, 0, 0], 1.0), ([1.0, 1.0, 0], np.sqrt(0.5)), ([0.5, -2, 0], 2.0)):
        assert point_triangle_distance(np.array(p), a, b, c)[0] == pytest.approx(d)


def test_spec_round_trip_and_validation():
    rng = np.random.default_rng(3)
    for k in range(60):
        spec = gm.sample_garment(rng, (None, "male", "female")[k % 3])
        d = spec.to_json()
        assert gm.GarmentSpec.from_json(json.loads(json.dumps(d))) == spec
        assert gm.GarmentSpec.from_json(json.dumps(d)) == spec
    with pytest.raises(ValueError, match="bottom"):
        gm.GarmentSpec(bottom="kilt")
    with pytest.raises(ValueError, match="top_thickness"):
        gm.GarmentSpec(top_thickness=-0.01)
    with pytest.raises(ValueError, match="unknown"):
        gm.GarmentSpec.from_json({"top": "shirt", "cape": True})


def test_sampling_ranges_and_odds():
    draws = {s: [gm.sample_garment(np.random.default_rng(1000 + k), s) for k in range(1500)]
             for s in ("male", "female")}
    for sex, specs in draws.items():
        for attr, values in (("top", gm.TOPS), ("bottom", gm.BOTTOMS), ("hair", gm.HAIRS)):
            assert {getattr(s, attr) for s in specs} == set(values), (sex, attr)  # every choice possible
        for s in specs:
            lo, hi = gm.RANGES["top_thickness"][s.top]
            assert lo <= s.top_thickness <= hi
            lo, hi = gm.RANGES["bottom_length"][s.bottom]
            assert lo <= s.bottom_length <= hi
            lo, hi = gm.RANGES["hair_size"][s.hair]
            assert lo <= s.hair_size <= hi
    frac = {sex: np.mean([s.bottom == "skirt" for s in specs]) for sex, specs in draws.items()}
    long_hair = {sex: np.mean([s.hair in ("long", "ponytail", "bun") for s in specs]) for sex, specs in draws.items()}
    assert frac["female"] > 3 * frac["male"] > 0
    assert long_hair["female"] > 2 * long_hair["male"] > 0
    a = gm.sample_garment(np.random.default_rng(7), "female")
    assert a == gm.sample_garment(np.random.default_rng(7), "female")


@pytest.mark.parametrize("spec", [
    gm.GarmentSpec("shirt", "trousers", "short", top_thickness=0.03, top_looseness=1.0, hair_size=0.03),
    gm.GarmentSpec("tank", "skirt", "long", bottom_length=0.75, bottom_looseness=1.0, hair_size=0.4),
    gm.GarmentSpec("none", "shorts", "ponytail", bottom_length=0.2, hair_size=0.3),
])
def test_clothed_silhouette_contains_the_naked_one(body, spec):
    layer = gm.GarmentLayer(body, spec, FPS)
    q, root = rest_frame(body)
    rest = body.pose(q[None], root[None])[0]
    qb, rootb, bent = bent_frame(body)
    for q_, r_, v_ in ((q, root, rest), (qb, rootb, bent)):
        layer.reset()
        merged = layer.step(q_, r_, v_)
        layer.reset()
        surfaces = layer.step(q_, r_, v_, merge=False)
        assert len(merged) == 1 and surfaces[0][1] is body.faces
        assert np.array_equal(merged[0][0], np.concatenate([s[0] for s in surfaces]))
        for cam in cameras(r_):
            naked = rasterize_silhouette(cam, v_, body.faces)
            clothed = union(cam, surfaces)
            assert np.array_equal(union(cam, merged), clothed)
            assert naked.sum() > 2000
            assert not np.any(naked & ~clothed), (cam.name, int((naked & ~clothed).sum()))  # measured 0
            assert clothed.sum() > naked.sum()


def test_thickness_matches_the_spec(body):
    spec = gm.GarmentSpec("tshirt", "trousers", "short", top_thickness=0.02, bottom_thickness=0.012,
                          shoe_thickness=0.008, sleeve_length=0.3, bottom_length=0.95, hair_size=0.025)
    layer = gm.GarmentLayer(body, spec, FPS)
    q, root = rest_frame(body)
    v = body.pose(q[None], root[None])[0]
    clothed = layer.step(q, root, v)[0][0]
    J = dict(zip(TC_JOINTS, body.rest_joints))
    sk = body.skeleton
    ends = {n: sk.rest_positions()[sk.index(n)] for n in ("Head_End", "LeftHand_End")}

    def surface_vertex(point, direction):
        """The body vertex farthest along ``direction`` among those within 3 cm of the line."""
        d = np.asarray(direction, float) / np.linalg.norm(direction)
        rel = v - point
        near = np.linalg.norm(rel - np.outer(rel @ d, d), axis=1) < 0.03
        return int(np.nonzero(near)[0][np.argmax(rel[near] @ d)])

    cases = {  # body point -> expected thickness
        "chest": (surface_vertex(J["Spine2"], [1, 0, 0]), spec.top_thickness),
        "upper back": (surface_vertex(J["Spine2"], [-1, 0, 0]), spec.top_thickness),
        "upper arm": (surface_vertex(0.8 * J["LeftArm"] + 0.2 * J["LeftForeArm"], [0, 0, 1]), spec.top_thickness),
        "thigh": (surface_vertex(0.5 * (J["RightUpLeg"] + J["RightLeg"]), [1, 0, 0]), spec.bottom_thickness),
        "shin": (surface_vertex(0.5 * (J["LeftLeg"] + J["LeftFoot"]), [1, 0, 0]), spec.bottom_thickness),
        "crown": (surface_vertex(ends["Head_End"] - [0, 0, 0.05], [0, 0, 1]), spec.hair_size),
        "forearm": (surface_vertex(0.5 * (J["LeftForeArm"] + J["LeftHand"]), [0, 0, 1]), 0.0),
        "palm": (surface_vertex(0.5 * (J["LeftHand"] + ends["LeftHand_End"]), [0, 0, -1]), 0.0),
        "face": (surface_vertex(J["Head"] + [0, 0, 0.08], [1, 0, 0]), 0.0),
        "neck": (surface_vertex(0.5 * (J["Neck"] + J["Head"]), [1, 0, 0]), 0.0),
    }
    f = body.faces
    a, b, c = clothed[f[:, 0]], clothed[f[:, 1]], clothed[f[:, 2]]
    for name, (i, t) in cases.items():
        offset = np.linalg.norm(clothed[i] - v[i])
        dist = point_triangle_distance(v[i], a, b, c).min()   # the body point to the garment surface
        assert offset == pytest.approx(t, abs=1e-9), name
        assert dist == pytest.approx(t, abs=0.002 + 0.1 * t), (name, dist)  # measured within 5 %


def test_offset_of_a_sphere_grows_its_radius():
    """Analytic case: a sphere 'body' (all weight on Spine2, inside the shirt's region) offset by
    t has radius r + t, also when the whole body is turned and moved."""
    sk = BodyShape().skeleton()
    verts, faces = gm._icosphere(3)
    r = 0.09
    centre = sk.rest_positions()[sk.index("Spine2")] + np.array([0.0, 0.0, 0.01])
    W = np.zeros((len(verts), len(TC_JOINTS)))
    W[:, TC_JOINTS.index("Spine2")] = 1.0
    sphere = bm.BodyMesh(centre + r * verts, faces, W, sk, {}, np.zeros((21, 3)))
    t = 0.021
    layer = gm.GarmentLayer(sphere, gm.GarmentSpec("shirt", "trousers", "none", top_thickness=t), FPS)
    turn = cv.axis_angle_to_quat(np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]), 1.1)
    for q1, move in ((np.array([1.0, 0, 0, 0]), np.zeros(3)), (turn, np.array([1.0, -2.0, 0.5]))):
        q = np.tile(q1, (sk.num_joints, 1))
        root = sk.rest_positions()[0] + move
        v = sphere.pose(q[None], root[None])[0]
        c = v.mean(0)
        out = layer.step(q, root, v)[0][0]
        assert np.allclose(np.linalg.norm(v - c, axis=1), r)
        assert np.allclose(np.linalg.norm(out - c, axis=1), r + t, atol=1e-6 * r)
        # the polyhedron scaled by (r + t) / r; area-weighted normals lean off radial by a hair,
        # sliding the vertices along the sphere (measured 1.5e-5 relative)
        assert bm.mesh_volume(out, faces) == pytest.approx(bm.mesh_volume(v, faces) * ((r + t) / r) ** 3, rel=4e-5)


def test_determinism_and_reset(body):
    spec = gm.sample_garment(np.random.default_rng(11), "female")
    assert spec == gm.sample_garment(np.random.default_rng(11), "female")
    q0, root0 = rest_frame(body)
    qb, rootb, bent = bent_frame(body)
    rest = body.pose(q0[None], root0[None])[0]
    frames = [(q0, root0 + [0.02 * k, 0, 0], rest + [0.02 * k, 0, 0]) for k in range(5)] + [(qb, rootb, bent)]

    def run(layer):
        return [[s[0].copy() for s in layer.step(*f)] for f in frames]

    a = run(gm.GarmentLayer(body, spec, FPS))
    layer = gm.GarmentLayer(body, spec, FPS)
    b = run(layer)
    layer.reset()
    c = run(layer)
    for x, y, z in zip(a, b, c):
        assert all(np.array_equal(p, r) and np.array_equal(p, s) for p, r, s in zip(x, y, z))


def test_surfaces_are_closed(body):
    for spec in (gm.GarmentSpec("shirt", "skirt", "long", hair_size=0.3),
                 gm.GarmentSpec(bottom="skirt", hair="bun", hair_size=0.05),
                 gm.GarmentSpec(hair="ponytail", hair_size=0.2)):
        q, root = rest_frame(body)
        surfaces = gm.GarmentLayer(body, spec, FPS).step(q, root, body.pose(q[None], root[None])[0], merge=False)
        assert len(surfaces) == 1 + (spec.bottom == "skirt") + (spec.hair in ("long", "bun", "ponytail"))
        for v, f, _ in surfaces[1:]:
            e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
            _, counts = np.unique(e, axis=0, return_counts=True)
            assert np.all(counts == 2)
            assert bm.mesh_volume(v, f) > 0  # outward
        merged = gm.GarmentLayer(body, spec, FPS).step(q, root, body.pose(q[None], root[None])[0])
        assert len(merged) == 1
        f = merged[0][1]
        e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        assert np.all(np.unique(e, axis=0, return_counts=True)[1] == 2)


def hem_centre(layer, surfaces) -> np.ndarray:
    skirt = surfaces[1][0]
    n = gm.RING_POINTS
    return skirt[(gm.SKIRT_RINGS - 1) * n:gm.SKIRT_RINGS * n].mean(0)


def test_skirt_hem_lags_a_hip_acceleration_and_settles(body):
    """The hips stand still, accelerate at 3 m/s² along +X for 0.5 s, then glide at 1.5 m/s.
    Oracle: a damped spring's steady state under a constant acceleration a, a lag of a/ω²
    behind, then a decay of the lag back to 0 once the acceleration stops."""
    spec = gm.GarmentSpec("tshirt", "skirt", "short", bottom_length=0.6)
    layer = gm.GarmentLayer(body, spec, FPS)
    q, root0 = rest_frame(body)
    rest = body.pose(q[None], root0[None])[0]
    acc, t_on, t_off, n = 3.0, 0.5, 1.0, int(5.0 * FPS)
    lags = []
    for k in range(n):
        t = k / FPS
        ta = np.clip(t - t_on, 0.0, t_off - t_on)
        x = 0.5 * acc * ta ** 2 + acc * (t_off - t_on) * max(t - t_off, 0.0)
        shift = np.array([x, 0.0, 0.0])
        s = layer.step(q, root0 + shift, rest + shift, merge=False)
        lags.append(hem_centre(layer, s)[0] - (root0[0] + x))
    lags = np.array(lags) - lags[0]
    w = 2 * np.pi * gm.SPRING_HZ["skirt"]
    during = lags[int((t_off - 0.05) * FPS)]
    assert during < -0.3 * acc / w ** 2                      # the hem trails the hips
    assert lags.min() == pytest.approx(-acc / w ** 2, rel=0.5)  # about the steady-state lag
    after = lags[int((t_off + 0.2) * FPS):]
    assert after.max() > 0.05 * acc / w ** 2                 # it swings past (underdamped)
    assert np.abs(lags[-int(0.5 * FPS):]).max() < 0.05 * acc / w ** 2   # and settles


def test_looseness_only_adds_offset(body):
    """During a motion the cloth stands off the skin by at least its static thickness; loose
    cloth bulges more than that somewhere, tight cloth (looseness 0) never."""
    q, root0 = rest_frame(body)
    rest = body.pose(q[None], root0[None])[0]
    for loose in (0.0, 1.0):
        spec = gm.GarmentSpec("shirt", "trousers", "none", top_looseness=loose, bottom_looseness=loose)
        layer = gm.GarmentLayer(body, spec, FPS)
        extra = []
        for k in range(40):
            shift = np.array([0.1 * np.sin(2 * np.pi * 2.0 * k / FPS), 0.0, 0.0])  # 2 Hz shaking
            out = layer.step(q, root0 + shift, rest + shift)[0][0]
            extra.append(np.linalg.norm(out - rest - shift, axis=1) - layer.thickness)
        extra = np.array(extra)
        assert extra.min() > -1e-9
        assert (extra.max() > 0.005) if loose else (extra.max() < 1e-9)


def test_unseen_random_subjects_render_without_holes():
    """Random subjects in random garments (seeds used nowhere else), T-pose, four rig cameras at
    480x270: the union of the surfaces is one blob; the skirt and hair surfaces rasterize as a
    ray cast of their triangles sees them (no triangle lost)."""
    rng = np.random.default_rng(2024)
    rig = default_rig(480, 270)
    extras = 0
    for k in range(2):
        shape = random_shape(rng, f"r{k}")
        body = bm.fit_phenotype(shape.skeleton(), shape.mass, shape.sex)
        q, root = rest_frame(body)
        v = body.pose(q[None], root[None])[0]
        for j in range(3):
            spec = gm.sample_garment(rng, shape.sex if j < 2 else ("female" if shape.sex == "male" else "male"))
            surfaces = gm.GarmentLayer(body, spec, FPS).step(q, root, v, merge=False)
            for cam in rig[:4]:
                m = union(cam, surfaces)
                _, blobs = ndimage.label(m, structure=np.ones((3, 3)))
                assert m.sum() > 200
                assert blobs == 1, (spec, cam.name, blobs)
            for sv, sf, _ in surfaces[1:]:
                extras += 1
                mask = rasterize_silhouette(rig[0], sv, sf)
                oracle = ray_cast(rig[0], sv, sf)
                assert oracle.sum() > 10
                assert (mask ^ oracle).sum() <= max(3, 0.02 * oracle.sum()), spec
    assert extras >= 2  # the draws above hold a skirt or hair volumes
