"""random_rig against its oracles: determinism in the rng, the sampled ranges, every camera seeing a
standing subject at the centre (Camera.project), and the default rig inside the sampled support."""
from __future__ import annotations

import math

import numpy as np
import pytest

from totalcap.sim.studio.rig import (
    _DEFAULT_RIG,
    CAPTURE_VOLUME,
    DESIGN_HEIGHT,
    DESIGN_WIDTH,
    RigRanges,
    default_rig,
    max_focal_to_fit,
    random_rig,
    volume_points,
)

R = RigRanges()
SEEDS = range(150)


@pytest.fixture(scope="module")
def rigs():
    """150 random rigs at the design resolution."""
    return [random_rig(np.random.default_rng(s), width=DESIGN_WIDTH, height=DESIGN_HEIGHT) for s in SEEDS]


def _same(a, b) -> bool:
    return all(x.name == y.name and x.width == y.width and x.height == y.height and x.fx == y.fx
               and x.fy == y.fy and x.cx == y.cx and x.cy == y.cy and x.k1 == y.k1
               and np.array_equal(x.R, y.R) and np.array_equal(x.t, y.t) for x, y in zip(a, b)) and len(a) == len(b)


def _standing_subject() -> np.ndarray:
    """Points (m, Z up) of a 0.8 x 0.8 x 2.0 m box standing at the volume centre: its corners,
    edge midpoints and face centres (a tall subject, arms a little out)."""
    g = np.array(np.meshgrid([-0.4, 0.0, 0.4], [-0.4, 0.0, 0.4], [0.0, 1.0, 2.0], indexing="ij"))
    return g.reshape(3, -1).T


def test_deterministic_in_the_rng():
    a = random_rig(np.random.default_rng(12))
    b = random_rig(np.random.default_rng(12))
    c = random_rig(np.random.default_rng(13))
    assert _same(a, b)
    assert not _same(a, c)
    # the same state draws the same rig whatever came before in another generator
    rng = np.random.default_rng(12)
    assert _same(random_rig(rng), a) and not _same(random_rig(rng), a)


def test_counts_names_and_ranges(rigs):
    counts = [len(r) for r in rigs]
    assert set(counts) == set(range(R.cameras[0], R.cameras[1] + 1))   # every count drawn in 150 rigs
    f_lo = R.focal_px[0] * (1 - R.focal_jitter)
    fx_all, heights, dists = [], [], []
    for rig in rigs:
        assert [c.name for c in rig] == [f"cam{k + 1}" for k in range(len(rig))]
        centers = np.array([c.center for c in rig])
        az = np.unwrap(np.arctan2(centers[:, 1], centers[:, 0]))
        assert np.all(np.diff(az) > 0) and az[-1] - az[0] < 2 * np.pi    # counter-clockwise, one turn
        for c in rig:
            d, h = float(np.hypot(*c.center[:2])), float(c.center[2])
            dists.append(d)
            heights.append(h)
            fx_all.append(c.fx)
            e = math.sqrt(R.ellipse[1])
            assert R.radius_m[0] * (1 - R.radius_jitter) / e - 1e-9 <= d <= R.radius_m[1] * (1 + R.radius_jitter) * e + 1e-9
            assert R.height_m[0] - R.height_jitter_m - 1e-9 <= h <= R.height_m[1] + R.height_jitter_m + 1e-9
            assert c.fx <= R.focal_px[1] * (1 + R.focal_jitter) + 1e-9
            assert abs(c.fy / c.fx - 1) <= R.aspect_jitter + 1e-12
            assert abs(c.cx - (DESIGN_WIDTH - 1) / 2) <= R.principal_offset_px + 1e-9
            assert abs(c.cy - (DESIGN_HEIGHT - 1) / 2) <= R.principal_offset_px + 1e-9
            assert abs(c.k1) <= R.k1
            # roll: the image x axis leaves the horizontal by at most roll_deg
            x_up, fwd_up = c.R[0] @ [0, 0, 1], c.R[2] @ [0, 0, 1]
            assert abs(math.degrees(math.asin(x_up / math.sqrt(1 - fwd_up ** 2)))) <= R.roll_deg + 1e-6
            # the optical axis points down towards the volume, within the aim jitter of the centre
            ray_t = -c.center[:2] @ c.R[2][:2] / (c.R[2][:2] @ c.R[2][:2])
            closest = c.center + ray_t * c.R[2]
            assert np.hypot(*closest[:2]) < 2 * R.aim_jitter_m
    # the spread covers the ranges (not stuck at the caps)
    assert min(dists) < R.radius_m[0] and max(dists) > R.radius_m[1] and min(heights) < 1.5 and max(heights) > 3.1
    assert np.percentile(fx_all, 90) > 1500 and min(fx_all) > 0.5 * f_lo


def test_every_camera_sees_a_standing_subject_and_the_volume(rigs):
    body = _standing_subject()
    vol = volume_points(k=90)      # a denser outline than random_rig fits to
    for s, rig in zip(SEEDS, rigs):
        for c in [*rig, *random_rig(np.random.default_rng(s), width=480, height=270)]:
            for pts, margin in ((body, 0.0), (vol, 0.0)):
                uv, z = c.project(pts)
                assert np.all(z > 0), (s, c.name)
                assert np.all((uv >= -0.5 + margin) & (uv <= np.array([c.width, c.height]) - 0.5 - margin)), (s, c.name)
        # the capture volume fits with the margin at the design size, and the focal cap is tight
        for c in rig:
            uv, _ = c.project(volume_points())
            assert uv[:, 0].min() >= R.margin_px - 1e-6 and uv[:, 0].max() <= DESIGN_WIDTH - 1 - R.margin_px + 1e-6
            assert uv[:, 1].min() >= R.margin_px - 1e-6 and uv[:, 1].max() <= DESIGN_HEIGHT - 1 - R.margin_px + 1e-6


def test_max_focal_to_fit_is_the_limit():
    c = default_rig(DESIGN_WIDTH, DESIGN_HEIGHT)[0]
    pts = volume_points()
    f = max_focal_to_fit(c, pts, 20.0)
    from dataclasses import replace

    def worst(fx):   # the smallest distance of a projected point to the image border minus the margin
        cam = replace(c, fx=fx, fy=fx * c.fy / c.fx)
        uv, _ = cam.project(pts)
        return min(uv[:, 0].min(), uv[:, 1].min(), DESIGN_WIDTH - 1 - uv[:, 0].max(), DESIGN_HEIGHT - 1 - uv[:, 1].max()) - 20.0

    assert abs(worst(f)) < 1e-6 and worst(0.99 * f) > 0 and worst(1.01 * f) < 0


def test_the_default_rig_is_inside_the_support():
    cams = default_rig(DESIGN_WIDTH, DESIGN_HEIGHT)
    n = len(cams)
    assert R.cameras[0] <= n <= R.cameras[1]
    az = np.array([row[1] for row in _DEFAULT_RIG])
    dist = np.array([row[2] for row in _DEFAULT_RIG])
    height = np.array([row[3] for row in _DEFAULT_RIG])
    # a circular ring (ellipse aspect 1, the range's low end) of mean radius and height in range
    assert R.ellipse[0] == 1.0
    assert R.radius_m[0] <= dist.mean() <= R.radius_m[1] and np.all(np.abs(dist / dist.mean() - 1) <= R.radius_jitter)
    assert R.height_m[0] <= height.mean() <= R.height_m[1]
    assert np.all(np.abs(height - height.mean()) <= R.height_jitter_m)
    # azimuths: even spacing from cam1's, each within the jitter
    spacing = 360.0 / n
    assert np.all(np.abs(az - az[0] - spacing * np.arange(n)) <= R.azimuth_jitter * spacing)
    for (name, _, _, _, f, aspect, (dcx, dcy), k1, aim), c in zip(_DEFAULT_RIG, cams):
        assert R.aim_height_m[0] <= 1.0 <= R.aim_height_m[1] and np.all(np.abs(aim) <= R.aim_jitter_m)
        assert abs(aspect) <= R.aspect_jitter and abs(dcx) <= R.principal_offset_px and abs(dcy) <= R.principal_offset_px
        assert abs(k1) <= R.k1
        assert R.focal_px[0] <= f <= R.focal_px[1]
        assert f <= max_focal_to_fit(c, volume_points(), R.margin_px)   # the cap leaves it as it is
    # the real TotalCapture figures (FORMATS.md): 5-6 m from the centre, 2-2.5 m high, 1280-1400 px
    assert R.radius_m[0] <= 5.0 and 6.0 <= R.radius_m[1] and R.height_m[0] <= 2.0 and 2.5 <= R.height_m[1]
    assert R.focal_px[0] <= 1280 and 1400 <= R.focal_px[1]
    assert CAPTURE_VOLUME[1] >= 2.0


def test_the_pvh_capture_region_covers_the_volume():
    """The estimator's capture region (floor points seen by enough cameras, with the point 2.5 m above)
    of every random rig holds the capture volume's disc: the visual branch places its grids there."""
    from totalcap.estimator.pvh import capture_region

    r = CAPTURE_VOLUME[0]
    for s in range(20):
        reg = capture_region(random_rig(np.random.default_rng(s), width=320, height=180))
        lo, hi = np.asarray(reg.center) - np.asarray(reg.size) / 2, np.asarray(reg.center) + np.asarray(reg.size) / 2
        assert np.all(lo[:2] <= -r) and np.all(hi[:2] >= r), (s, lo, hi)
