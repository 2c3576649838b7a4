"""Silhouette rendering and matte noise against oracles: analytic sphere projections, MuJoCo's
own geom poses and ray casts, and the clean masks.

Rendering here is software OpenGL (Mesa, headless EGL), all at small sizes.
"""
from __future__ import annotations

from dataclasses import replace

import totalcap.sim  # noqa: F401  - first: sets MUJOCO_GL=egl before MuJoCo loads its GL backend
import mujoco
import numpy as np
import pytest

from totalcap.sim.core.camera import Camera, look_at
from totalcap.sim.studio.humanoid import compile_humanoid
from totalcap.sim.studio.render import MATTE_PRESETS, MatteNoise, MatteNoiser, SilhouetteRenderer, add_cameras
from totalcap.sim.studio.rig import default_rig

W, H = 480, 270


def _sphere_model(centers, radius, cams=(), floor=True):
    spec = mujoco.MjSpec()
    if floor:
        spec.worldbody.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[5, 5, 0.1])
    for i, c in enumerate(centers):
        spec.worldbody.add_geom(name=f"s{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[radius, 0, 0], pos=c)
    spec.visual.quality.numslices = 64  # a finer sphere mesh: the polygon is the rendering error
    spec.visual.quality.numstacks = 64
    add_cameras(spec, list(cams))
    m = spec.compile()
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"s{i}") for i in range(len(centers))]
    return m, d, ids


def _analytic_sphere_mask(cam: Camera, center, radius) -> np.ndarray:
    """Pixels whose (distorted) ray hits the sphere: |c x d|^2 <= r^2 |d|^2, d.c > 0."""
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(float)
    xy = cam.undistort(np.stack([u, v], -1))
    d = np.concatenate([xy, np.ones_like(xy[..., :1])], -1)
    c = cam.to_camera(np.asarray(center, float))
    return ((np.cross(d, c) ** 2).sum(-1) <= radius ** 2 * (d ** 2).sum(-1)) & (d @ c > 0)


def _iou(a, b) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def _centroid(mask) -> np.ndarray:
    v, u = np.nonzero(mask)
    return np.array([u.mean(), v.mean()])


def _odd_camera(k1=0.0) -> Camera:
    """Principal point well off centre, fx != fy: exercises the sign and offset of the mapping."""
    cam = look_at("odd", [3.5, 3.9, 1.4], [0.2, -0.1, 1.1], W, H, 330.0, k1=k1)
    return replace(cam, cx=cam.cx + 31.0, cy=cam.cy - 17.0, fy=cam.fy * 1.03)


def test_model_cameras_match_project():
    """add_cameras: MuJoCo's own camera (renderer.update_scene(data, name)) sees each small sphere
    where Camera.project puts it. Tolerances: the centroid of a rasterised disc of ~4 px radius
    is within ~0.15 px of the true centre; a sign error on the principal point would be 30 px."""
    cams = [default_rig(W, H)[i] for i in (0, 3, 6)] + [_odd_camera()]
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1.0, -1.0, 0.3], [1.0, 1.0, 1.9], (12, 3))
    m, d, ids = _sphere_model(pts, 0.06, cams, floor=False)
    m.vis.quality.offsamples = 0
    with mujoco.Renderer(m, H, W) as r:
        r.enable_segmentation_rendering()
        for cam in cams:
            r.update_scene(d, cam.name)
            seg = r.render()[..., 0]
            uv, _ = cam.project(pts)
            errs = []
            for g, p in zip(ids, pts):
                blob = seg == g
                ana = _analytic_sphere_mask(cam, p, 0.06)
                if ana.sum() < 10 or blob[[0, -1]].any() or blob[:, [0, -1]].any():
                    continue  # occluded by another sphere or cut by the border
                if _iou(blob, ana) < 0.95:
                    continue  # partly hidden behind another sphere
                errs.append(_centroid(blob) - _centroid(ana))
                np.testing.assert_allclose(_centroid(blob), uv[ids.index(g)], atol=0.5)
            errs = np.array(errs)
            assert len(errs) >= 8
            assert np.abs(errs).max() < 0.15, (cam.name, errs)


@pytest.mark.parametrize("which", ["cam1", "cam3", "cam6", "odd", "barrel", "pincushion"])
def test_sphere_silhouette_matches_analytic_projection(which):
    cams = {c.name: c for c in default_rig(W, H)}
    cams["odd"] = _odd_camera()
    cams["barrel"] = replace(_odd_camera(-0.15), name="barrel")
    cams["pincushion"] = replace(_odd_camera(0.2), name="pincushion")
    cam = cams[which]
    # a sphere that lands away from the image centre, where the radial term moves pixels most
    target_uv = np.array([0.15 * W, 0.3 * H])
    xy = cam.undistort(target_uv)
    center = np.asarray(cam.R).T @ (np.array([xy[0], xy[1], 1.0]) * 5.0 - np.asarray(cam.t))
    assert center[2] > 0.4  # clear of the floor
    m, d, ids = _sphere_model([center], 0.3)
    with SilhouetteRenderer(m, [cam], ids) as r:
        mask = r.render(d)[0] > 0
        labels = r.render_labels(d)[0]
    ana = _analytic_sphere_mask(cam, center, 0.3)
    assert ana.sum() > 800
    assert _iou(mask, ana) >= 0.98
    assert np.array_equal(labels == ids[0], mask) or _iou(labels == ids[0], mask) > 0.97
    floor_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    assert (labels == floor_id).sum() > 1000 and not mask[labels == floor_id].any()  # floor: background
    if abs(cam.k1) > 1e-3:
        # the remap matters: the undistorted pinhole render would be off by several pixels here
        undistorted = _analytic_sphere_mask(replace(cam, k1=0.0), center, 0.3)
        assert _iou(undistorted, ana) < 0.8


# ---------------------------------------------------------------------------
# A small articulated body (the humanoid engineer's model is tested too when present)
# ---------------------------------------------------------------------------
TEST_BODY = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="5 5 0.1"/>
    <geom name="prop" type="box" size="0.15 0.15 0.4" pos="1.2 0.9 0.4"/>
    <body name="pelvis" pos="0 0 0.95">
      <freejoint name="root"/>
      <geom name="pelvis" type="capsule" fromto="0 -0.1 0 0 0.1 0" size="0.1"/>
      <geom name="torso" type="capsule" fromto="0 0 0.05 0 0 0.45" size="0.13"/>
      <geom name="head" type="sphere" pos="0 0 0.68" size="0.11"/>
      <body name="rarm" pos="0 -0.2 0.42"><joint name="rsh" type="ball"/>
        <geom name="ruarm" type="capsule" fromto="0 0 0 0 -0.3 0" size="0.045"/>
        <body pos="0 -0.3 0"><joint name="rel" type="ball"/>
          <geom name="rlarm" type="capsule" fromto="0 0 0 0 -0.28 0" size="0.038"/></body></body>
      <body name="larm" pos="0 0.2 0.42"><joint name="lsh" type="ball"/>
        <geom name="luarm" type="capsule" fromto="0 0 0 0 0.3 0" size="0.045"/>
        <body pos="0 0.3 0"><joint name="lel" type="ball"/>
          <geom name="llarm" type="capsule" fromto="0 0 0 0 0.28 0" size="0.038"/></body></body>
      <body name="rleg" pos="0 -0.1 -0.05"><joint name="rhip" type="ball"/>
        <geom name="rthigh" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.07"/>
        <body pos="0 0 -0.42"><joint name="rknee" type="ball"/>
          <geom name="rshin" type="capsule" fromto="0 0 0 0 0 -0.38" size="0.055"/>
          <body name="rfoot" pos="0 0 -0.42"><geom name="rfoot" type="box" pos="0.06 0 0" size="0.11 0.045 0.035"/></body></body></body>
      <body name="lleg" pos="0 0.1 -0.05"><joint name="lhip" type="ball"/>
        <geom name="lthigh" type="capsule" fromto="0 0 0 0 0 -0.4" size="0.07"/>
        <body pos="0 0 -0.42"><joint name="lknee" type="ball"/>
          <geom name="lshin" type="capsule" fromto="0 0 0 0 0 -0.38" size="0.055"/>
          <body name="lfoot" pos="0 0 -0.42"><geom name="lfoot" type="box" pos="0.06 0 0" size="0.11 0.045 0.035"/></body></body></body>
    </body>
  </worldbody>
</mujoco>
"""


def _posed(model: mujoco.MjModel, rng: np.random.Generator, scale=0.5) -> mujoco.MjData:
    """Data with random ball-joint rotations (rotation vectors of std ``scale`` rad)."""
    from totalcap.sim.core.conventions import rotvec_to_quat
    d = mujoco.MjData(model)
    for j in range(model.njnt):
        a = model.jnt_qposadr[j]
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_BALL:
            d.qpos[a:a + 4] = rotvec_to_quat(rng.normal(0.0, scale, 3))
        elif model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            d.qpos[a + 3:a + 7] = rotvec_to_quat(np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]))
    mujoco.mj_forward(model, d)
    return d


def _test_body():
    m = mujoco.MjModel.from_xml_string(TEST_BODY)
    ids = [g for g in range(m.ngeom) if m.geom_bodyid[g] != 0]
    feet = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("rfoot", "lfoot")]
    return m, ids, feet


def _humanoid():
    h = compile_humanoid()
    return h.model, list(h.body_geom_ids), [h.body_ids["LeftFoot"], h.body_ids["RightFoot"]]


def _bodies():
    return {"test_body": _test_body, "humanoid": _humanoid}


@pytest.mark.parametrize("body", sorted(_bodies()))
def test_projected_geom_centres_fall_in_their_own_label(body):
    """MuJoCo's geom poses are the oracle: the projected centre of every body geom that a ray
    cast (mj_ray) says is visible lies on that geom's label; and the mask is the union of
    the body labels (floor and prop excluded)."""
    model, body_ids, _ = _bodies()[body]()
    cams = default_rig(W, H) + [_odd_camera(k1=-0.1)]
    rng = np.random.default_rng(3)
    hits = total = 0
    with SilhouetteRenderer(model, cams, body_ids) as r:
        for _ in range(3):
            d = _posed(model, rng)
            labels = r.render_labels(d)
            masks = r.render_list(d)
            for cam, lab, mask in zip(cams, labels, masks):
                assert np.array_equal(np.isin(lab, body_ids), mask > 0) or cam.k1 != 0
                assert mask.any()
                for g in body_ids:
                    uv, _ = cam.project(d.geom_xpos[g])
                    u, v = np.round(uv).astype(int)
                    if not (1 <= u < cam.width - 1 and 1 <= v < cam.height - 1):
                        continue
                    # visible: the rays through the centre's pixel and its 4 neighbours hit g first
                    # (so the pixel is not on an occlusion edge, where rasterisation may round either way)
                    px = np.array([uv, uv + [1, 0], uv - [1, 0], uv + [0, 1], uv - [0, 1]])
                    rays = np.concatenate([cam.undistort(px), np.ones((5, 1))], 1) @ np.asarray(cam.R)
                    first = []
                    for ray in rays:
                        geomid = np.array([-1], np.int32)
                        mujoco.mj_ray(model, d, cam.center, ray, None, 1, -1, geomid)
                        first.append(geomid[0])
                    if any(f != g for f in first):
                        continue
                    total += 1
                    hits += lab[v, u] == g
    print(f"\n{body}: {hits}/{total} visible geom centres on their own label")
    assert total > 100
    assert hits / total >= 0.99, (hits, total)


def test_render_shape():
    """Eight binary masks of the rig's size (the timing: benchmarks/bench_timings.py)."""
    model, body_ids, _ = _test_body()
    cams = default_rig(W, H)
    d = _posed(model, np.random.default_rng(0))
    with SilhouetteRenderer(model, cams, body_ids) as r:
        masks = r.render(d)
    assert masks.shape == (8, H, W) and masks.dtype == np.uint8
    assert set(np.unique(masks)) == {0, 255}


def test_cameras_of_different_sizes():
    model, body_ids, _ = _test_body()
    cams = [default_rig(W, H)[0], default_rig(320, 180)[4]]
    d = _posed(model, np.random.default_rng(0))
    with SilhouetteRenderer(model, cams, body_ids) as r:
        masks = r.render_list(d)
        with pytest.raises(ValueError, match="differ in size"):
            r.render(d)
    assert [m.shape for m in masks] == [(H, W), (180, 320)]
    with SilhouetteRenderer(model, cams[1:], body_ids) as r:  # the same camera alone: same mask
        assert np.array_equal(r.render(d)[0], masks[1])
    with pytest.raises(ValueError, match="out of range"):
        SilhouetteRenderer(model, cams, [model.ngeom])


# ---------------------------------------------------------------------------
# Matte noise
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clean_frames():
    """Clean masks of the test body in a few poses, with its foot points."""
    model, body_ids, feet = _test_body()
    cams = default_rig(W, H)
    rng = np.random.default_rng(7)
    frames = []
    with SilhouetteRenderer(model, cams, body_ids) as r:
        for _ in range(3):
            d = _posed(model, rng, scale=0.3)
            frames.append((r.render(d), d.xpos[feet].copy()))
    return cams, frames


def _mean_iou(noisy, clean) -> float:
    return float(np.mean([_iou(n >= 128, c > 0) for n, c in zip(noisy, clean)]))


def test_matte_none_is_identity(clean_frames):
    cams, frames = clean_frames
    nz = MatteNoiser(MATTE_PRESETS["none"], np.random.default_rng(0), cams)
    for masks, feet in frames:
        out = nz.apply(masks, feet)
        assert out.dtype == np.uint8 and np.array_equal(out, masks)
    for a, b in zip(nz.perturbed_cameras(), cams):
        assert a is b


def test_matte_default_is_modest_and_deterministic(clean_frames):
    cams, frames = clean_frames
    ious = []
    for seed in range(4):
        nz = MatteNoiser(MATTE_PRESETS["default"], np.random.default_rng(seed), cams)
        outs = [nz.apply(m, f) for m, f in frames]
        ious += [_mean_iou(o, m) for o, (m, _) in zip(outs, frames)]
        again = MatteNoiser(MATTE_PRESETS["default"], np.random.default_rng(seed), cams)
        assert all(np.array_equal(again.apply(m, f), o) for o, (m, f) in zip(outs, frames))
        assert len(np.unique(outs[0])) > 20  # soft: graded probabilities, not a binary mask
    print(f"\ndefault matte IoU with clean: mean {np.mean(ious):.3f}, range {min(ious):.3f}-{max(ious):.3f}")
    assert 0.85 <= np.mean(ious) <= 0.98
    harsh = MatteNoiser(MATTE_PRESETS["harsh"], np.random.default_rng(0), cams)
    assert np.mean([_mean_iou(harsh.apply(m, f), m) for m, f in frames]) < np.mean(ious) - 0.05


def test_matte_shadows_fall_below_the_feet(clean_frames):
    cams, frames = clean_frames
    shadows_only = replace(MATTE_PRESETS["none"], shadow_prob=0.9, shadow_radius_m=0.2, shadow_fade_m=0.5)
    empty = np.zeros((len(cams), H, W), np.uint8)
    feet = np.array([[0.3, -0.4, 0.05], [-0.2, 0.5, 0.1]])
    out = MatteNoiser(shadows_only, np.random.default_rng(0), cams).apply(empty, feet)
    for cam, o in zip(cams, out):
        for f, strength in zip(feet, (0.9 * (1 - 0.05 / 0.5), 0.9 * (1 - 0.1 / 0.5))):
            u, v = np.round(cam.project(np.array([f[0], f[1], 0.0]))[0]).astype(int)
            assert o[v, u] == pytest.approx(255 * strength, abs=8)  # shadow offset std 0 here
        assert o.sum() > 0 and (o >= 128).sum() < 0.02 * o.size
    high = MatteNoiser(shadows_only, np.random.default_rng(0), cams).apply(empty, feet + [0, 0, 0.6])
    assert not high.any()  # feet 0.6 m up: no shadow


def test_matte_perturbed_cameras_small_and_seeded(clean_frames):
    cams, _ = clean_frames
    p = MATTE_PRESETS["default"]
    a = MatteNoiser(p, np.random.default_rng(5), cams).perturbed_cameras()
    b = MatteNoiser(p, np.random.default_rng(5), cams).perturbed_cameras()
    rot, shift = [], []
    for ca, cb, c in zip(a, b, cams):
        np.testing.assert_array_equal(ca.R, cb.R)
        np.testing.assert_array_equal(ca.t, cb.t)
        assert (ca.fx, ca.cx, ca.k1, ca.width) == (c.fx, c.cx, c.k1, c.width)
        rot.append(np.degrees(np.arccos(np.clip((np.trace(ca.R @ c.R.T) - 1) / 2, -1, 1))))
        shift.append(np.linalg.norm(ca.center - c.center))
    assert 0 < max(rot) < 6 * np.sqrt(3) * p.calib_rot_deg
    # the centre moves by the translation error plus the rotation error times the distance (~5.5 m)
    assert 0 < max(shift) < 6 * np.sqrt(3) * (p.calib_trans_m + np.deg2rad(p.calib_rot_deg) * 6)


def test_matte_noise_checks_shapes_and_scales():
    cams = default_rig(W, H)
    nz = MatteNoiser(MatteNoise(), np.random.default_rng(0), cams)
    with pytest.raises(ValueError, match="masks must be"):
        nz.apply(np.zeros((3, H, W), np.uint8))
    twice = MatteNoise().scaled(2.0)
    assert twice.blob_rate == 2 * MatteNoise().blob_rate and twice.shadow_prob <= 1.0
    assert MatteNoise().scaled(0.0) == MATTE_PRESETS["none"]
