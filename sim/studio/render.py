"""Silhouettes from MuJoCo's segmentation render, MuJoCo cameras from :class:`totalcap.sim.core.camera.Camera`,
and the matte error model.

Camera frames. A :class:`~totalcap.sim.core.camera.Camera` uses OpenCV's camera frame (x right, y down,
z forward); a MuJoCo camera looks along its -z axis with +y up. So the MuJoCo camera
orientation (columns = its axes in the world) is ``R.T @ diag(1, -1, -1)`` and its position
is ``Camera.center``.

Intrinsics (MuJoCo 4 ``resolution`` / ``focalpixel`` / ``principalpixel`` / ``sensorsize``),
pinned by the rendered-sphere oracle in ``tests/sim/test_render.py``: ``focalpixel = (fx, fy)``
and ``principalpixel = ((W - 1) / 2 - cx, (H - 1) / 2 - cy)``, i.e. MuJoCo's principal point is
an *offset from the image centre* whose x component acts with the opposite sign to OpenCV's
``cx`` (a positive value moves the principal point left) while its y component, in MuJoCo's
y-up image, moves it up. (Giving ``principalpixel = (cx, cy)`` shifts the image by about half
its size; the ~20 px error a first try saw was the sign of the offset.) MuJoCo 4.0.1's
``camprojection`` sensor ignores the principal offset altogether (it projects as if the
principal point were the image centre): use :meth:`Camera.project`, not that sensor.

Rendering. :class:`SilhouetteRenderer` does not depend on the model's own cameras: it sets
the OpenGL camera of the scene (pose and frustum) from each Camera, renders MuJoCo's
segmentation image, keeps the body geoms and, for a camera with a visible radial term
(more than 0.05 px anywhere), renders an undistorted canvas (padded, and twice as fine) and
remaps it with ``cv2.remap`` so that the mask follows :meth:`Camera.project` with ``k1``.

Speed (software Mesa GL on this project's shared 2-core CPU, the default humanoid, 8 cameras):
about 6-10 ms per camera at 480 x 270 for the masks and 1.5 ms per camera for the 'default'
matte noise; ~16 + 3 ms at 960 x 540.

Headless OpenGL: :mod:`sim` sets ``MUJOCO_GL=egl`` before MuJoCo is imported (a user's own
``MUJOCO_GL`` wins). Where EGL is unavailable (no libEGL / GPU driver), run with
``MUJOCO_GL=osmesa`` (needs libOSMesa and PyOpenGL) set in the environment *before* Python
imports ``sim`` or ``mujoco``: MuJoCo picks its GL backend once, at import.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, fields

import cv2
import mujoco
import numpy as np
from scipy.special import ndtr

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.camera import Camera

_CV_TO_MJ = np.diag([1.0, -1.0, -1.0])  # OpenCV camera axes -> MuJoCo camera axes (and back)
_SENSOR_WIDTH_M = 9.6e-3  # nominal sensor width given to MuJoCo; any value works, only ratios matter


def mujoco_camera_pose(cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """MuJoCo camera ``(pos (3,), quat (4,) w x y z)`` in the world frame for ``cam``."""
    return cam.center, cv.mat_to_quat(np.asarray(cam.R).T @ _CV_TO_MJ)


def add_cameras(spec: mujoco.MjSpec, cams: list[Camera]) -> None:
    """Add fixed world cameras named like ``cams`` to ``spec`` with the same intrinsics and pose.

    MuJoCo cannot render the radial term ``k1``: the MuJoCo camera is the undistorted pinhole
    (use :class:`SilhouetteRenderer` for distortion-correct masks). Also raises the offscreen
    framebuffer to fit the largest camera.
    """
    for c in cams:
        pos, quat = mujoco_camera_pose(c)
        mc = spec.worldbody.add_camera(name=c.name, pos=pos, quat=quat)
        mc.resolution = [c.width, c.height]
        mc.sensor_size = [_SENSOR_WIDTH_M, _SENSOR_WIDTH_M * c.height / c.width]
        mc.focal_pixel = [c.fx, c.fy]
        mc.principal_pixel = [(c.width - 1) / 2.0 - c.cx, (c.height - 1) / 2.0 - c.cy]
    if cams:
        g = spec.visual.global_
        g.offwidth = max(g.offwidth, max(c.width for c in cams))
        g.offheight = max(g.offheight, max(c.height for c in cams))


def _set_gl_camera(glcam, cam: Camera, near: float, far: float) -> None:
    """Point an ``MjvGLCamera`` like ``cam`` (undistorted pinhole), full ``cam.width x cam.height`` viewport.

    OpenGL frustum bounds on the near plane, y up: image column edge ``u = -0.5`` maps to the
    left bound, row edge ``v = -0.5`` to the top. ``frustum_width`` is MuJoCo's *half* width
    (pinned by the oracle test).
    """
    R = np.asarray(cam.R)
    left = near * (-0.5 - cam.cx) / cam.fx
    right = near * (cam.width - 0.5 - cam.cx) / cam.fx
    top = near * (cam.cy + 0.5) / cam.fy
    bottom = -near * (cam.height - 0.5 - cam.cy) / cam.fy
    glcam.pos[:] = cam.center
    glcam.forward[:] = R[2]
    glcam.up[:] = -R[1]
    glcam.orthographic = 0
    glcam.frustum_near = near
    glcam.frustum_far = far
    glcam.frustum_center = 0.5 * (left + right)
    glcam.frustum_width = 0.5 * (right - left)
    glcam.frustum_bottom = bottom
    glcam.frustum_top = top


@dataclass
class _View:
    cam: Camera          # the output camera (with k1)
    canvas: Camera       # the camera actually rendered (undistorted pinhole, maybe padded)
    maps: tuple | None   # cv2.remap maps (map_x, map_y) float32 (H, W), None when no remap is needed


def _make_view(cam: Camera, tol_px: float = 0.05, pad: int = 2) -> _View:
    """The render canvas for ``cam``: itself when the radial term moves no pixel by more than
    ``tol_px`` (a twentieth of a pixel, below the rasteriser's own accuracy: the real ``k1`` ~ 1e-5
    moves pixels by ~0.02 px even at 1920 x 1080); otherwise an undistorted pinhole with the
    same pose, at least twice as fine as the output everywhere and padded to hold the undistorted
    source of every output pixel, and the ``cv2.remap`` tables."""
    if cam.k1 == 0.0:
        return _View(cam, cam, None)
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(float)
    xy = cam.undistort(np.stack([u, v], axis=-1))
    if not np.all(np.isfinite(xy)):
        raise ValueError(f"camera {cam.name}: k1 = {cam.k1} folds the image (pixels without a pre-image)")
    su = cam.fx * xy[..., 0] + cam.cx  # where each output pixel comes from on an undistorted image
    sv = cam.fy * xy[..., 1] + cam.cy
    if max(np.abs(su - u).max(), np.abs(sv - v).max()) < tol_px:
        return _View(cam, cam, None)
    # render the canvas at least twice as fine as the output everywhere (the lens magnifies
    # where k1 > 0): bilinear remapping of a binary mask then keeps a sub-pixel boundary
    step = min(np.diff(su, axis=1).min(), np.diff(sv, axis=0).min())
    zoom = 2.0 / step
    su, sv = zoom * (su - cam.cx) + cam.cx, zoom * (sv - cam.cy) + cam.cy
    ox = min(0, int(np.floor(su.min())) - pad)
    oy = min(0, int(np.floor(sv.min())) - pad)
    w = max(cam.width - 1, int(np.ceil(su.max())) + pad) - ox + 1
    h = max(cam.height - 1, int(np.ceil(sv.max())) + pad) - oy + 1
    canvas = Camera(cam.name, w, h, zoom * cam.fx, zoom * cam.fy, cam.cx - ox, cam.cy - oy, 0.0, cam.R, cam.t)
    return _View(cam, canvas, ((su - ox).astype(np.float32), (sv - oy).astype(np.float32)))


class SilhouetteRenderer:
    """Body-only silhouettes of a MuJoCo scene seen by ``cams``.

    Args:
        model: the compiled model (it is copied; the copy gets the render settings:
            no multisampling, which would blend segmentation colours at edges, and a
            framebuffer big enough). The model need not contain cameras: each Camera drives
            the OpenGL camera directly.
        cams: the cameras; each mask has that camera's ``height x width``.
        body_geom_ids: geom ids that make up the subject. Every other geom (floor, props) is
            background but still occludes. Sites and other decorations are not drawn.
        near, far: clipping distances from each camera (m).

    ``render(data)`` -> ``(C, H, W) uint8`` in {0, 255} (C = len(cams), all cameras the same
    size; :meth:`render_list` otherwise). :meth:`render_labels` gives the geom id per pixel.
    ``data`` must be current (``mj_forward`` / ``mj_inverse`` / ``mj_kinematics`` called): geom
    poses are read from it.

    Implementation: MuJoCo's segmentation render (``mjRND_SEGMENT | mjRND_IDCOLOR``, what
    ``mujoco.Renderer.enable_segmentation_rendering`` does), with one offscreen GL context,
    one scene and one read buffer per canvas size shared by all cameras, and the segment-id
    decoding done by table look-up (``mujoco.Renderer``'s generic decoding costs ~5x the
    render itself at 480 x 270). Call :meth:`close` (or use ``with``).
    """

    def __init__(self, model: mujoco.MjModel, cams: list[Camera], body_geom_ids, near: float = 0.05,
                 far: float = 200.0):
        if not cams:
            raise ValueError("SilhouetteRenderer needs at least one camera")
        self.cams = list(cams)
        self.views = [_make_view(c) for c in self.cams]
        self.near, self.far = float(near), float(far)
        self.model = m = copy.deepcopy(model)
        m.vis.quality.offsamples = 0
        m.vis.global_.offwidth = max(v.canvas.width for v in self.views)
        m.vis.global_.offheight = max(v.canvas.height for v in self.views)
        ids = np.asarray(sorted(set(int(i) for i in body_geom_ids)), dtype=int)
        if ids.size and (ids.min() < 0 or ids.max() >= m.ngeom):
            raise ValueError(f"body_geom_ids out of range [0, {m.ngeom})")
        self.body_geom_ids = ids
        self._is_body = np.zeros(m.ngeom, dtype=bool)
        self._is_body[ids] = True
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0
        for g in (np.unique(m.geom_group[ids]) if ids.size else []):
            self._option.geomgroup[min(int(g), len(self._option.geomgroup) - 1)] = 1
        self._free_cam = mujoco.MjvCamera()
        self._free_cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        self._catmask = int(mujoco.mjtCatBit.mjCAT_STATIC) | int(mujoco.mjtCatBit.mjCAT_DYNAMIC)
        self._gl = self._con = None
        try:
            self._gl = mujoco.GLContext(m.vis.global_.offwidth, m.vis.global_.offheight)
            self._gl.make_current()
            self._con = mujoco.MjrContext(m, mujoco.mjtFontScale.mjFONTSCALE_100)
        except Exception as e:  # noqa: BLE001 - add the hint, keep the cause
            self.close()
            raise RuntimeError(
                f"could not create an offscreen OpenGL context with MuJoCo's {mujoco.GLContext.__module__} "
                f"backend ({e}). For headless rendering set MUJOCO_GL=egl (what sim sets, unless mujoco "
                "was imported before sim) or MUJOCO_GL=osmesa in the environment before Python imports "
                "sim or mujoco") from e
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._con)
        self._scene = mujoco.MjvScene(m, maxgeom=max(1000, 2 * m.ngeom))
        self._scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        self._scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        self._rgb = {(v.canvas.height, v.canvas.width): np.empty((v.canvas.height, v.canvas.width, 3), np.uint8)
                     for v in self.views}

    def _update(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Update the scene from ``data``; look-up tables segment id + 1 -> (geom id or -1, body mask)."""
        self._gl.make_current()
        sc = self._scene
        mujoco.mjv_updateScene(self.model, data, self._option, None, self._free_cam, self._catmask, sc)
        label = np.full(sc.ngeom + 1, -1, np.int32)
        geom_t = int(mujoco.mjtObj.mjOBJ_GEOM)
        for i in range(sc.ngeom):
            g = sc.geoms[i]
            if g.segid >= 0 and g.objtype == geom_t:
                label[g.segid + 1] = g.objid
        body = np.where(label >= 0, self._is_body[np.maximum(label, 0)], False).astype(np.uint8) * np.uint8(255)
        return label, body

    def _segment(self, view: _View) -> np.ndarray:
        """Render ``view``'s canvas; segment id + 1 per pixel (0 = nothing), rows top to bottom."""
        c = view.canvas
        for glcam in self._scene.camera:
            _set_gl_camera(glcam, c, self.near, self.far)
        buf = self._rgb[(c.height, c.width)]
        rect = mujoco.MjrRect(0, 0, c.width, c.height)
        mujoco.mjr_render(rect, self._scene, self._con)
        mujoco.mjr_readPixels(buf, None, rect, self._con)
        buf = buf[::-1]  # OpenGL rows run bottom to top
        if self._scene.ngeom < 255:
            return buf[..., 0]
        return buf[..., 0].astype(np.int32) | (buf[..., 1].astype(np.int32) << 8) | (buf[..., 2].astype(np.int32) << 16)

    def render_labels(self, data: mujoco.MjData) -> list[np.ndarray]:
        """Per camera ``(H, W) int32``: the id of the geom seen at each pixel, -1 for none
        (any geom, body or not; the radial term by nearest-neighbour remap)."""
        label, _ = self._update(data)
        out = []
        for v in self.views:
            lab = label[self._segment(v)]
            if v.maps is not None:
                lab = cv2.remap(lab.astype(np.float32), *v.maps, cv2.INTER_NEAREST,
                                borderMode=cv2.BORDER_CONSTANT, borderValue=-1).astype(np.int32)
            out.append(lab)
        return out

    def render_list(self, data: mujoco.MjData) -> list[np.ndarray]:
        """Per camera ``(H, W) uint8`` body mask in {0, 255} (cameras may differ in size)."""
        _, body = self._update(data)
        out = []
        for v in self.views:
            mask = body[self._segment(v)]
            if v.maps is not None:  # bilinear on the (finer) mask, then threshold: sub-pixel boundary
                mask = cv2.remap(mask, *v.maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
                mask = np.where(mask >= 128, np.uint8(255), np.uint8(0))
            out.append(mask)
        return out

    def render(self, data: mujoco.MjData) -> np.ndarray:
        """``(C, H, W) uint8`` body masks in {0, 255}, one per camera (all cameras the same size)."""
        masks = self.render_list(data)
        if len({m.shape for m in masks}) != 1:
            raise ValueError("cameras differ in size; use render_list()")
        return np.stack(masks)

    def close(self) -> None:
        """Free the OpenGL resources (idempotent)."""
        if self._con is not None:
            self._gl.make_current()
            self._con.free()
            self._con = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass


# ---------------------------------------------------------------------------
# The matte error model
# ---------------------------------------------------------------------------
@dataclass(frozen=True)
class MatteNoise:
    """Background-subtraction artefacts of a studio matte, as in TotalCapture's mattes.

    Image sizes are in pixels **at 1080 rows** (the TotalCapture video height) and scale with
    each camera's height; world sizes are in metres. A matte value is the foreground
    probability x 255. Per-camera values (edge softness, erosion/dilation, calibration error)
    are drawn once, when the :class:`MatteNoiser` is made; blobs, holes and shadows per frame.
    """

    edge_sigma_px: float = 4.0
    """Soft boundary: std of the Gaussian ramp across the silhouette edge (px @1080). Colour-
    distance background subtraction on compressed HD video grades the edge over a few pixels."""
    edge_sigma_jitter: float = 0.3
    """Relative per-camera spread of ``edge_sigma_px`` (cameras differ in focus and exposure)."""
    dilate_px: float = 1.5
    """Std of the per-camera boundary shift (px @1080), positive = dilation, negative = erosion:
    each camera's subtraction threshold is tuned by hand, so some mattes are fat, some thin."""
    blob_rate: float = 0.4
    """Mean number (Poisson) of false-foreground blobs per camera and frame: flicker,
    reflections, cables and noise passing the threshold."""
    blob_radius_px: tuple[float, float] = (6.0, 30.0)
    """Range of a blob's semi-axes (px @1080), drawn uniformly."""
    blob_prob: tuple[float, float] = (0.3, 0.9)
    """Range of a blob's foreground probability."""
    hole_rate: float = 0.4
    """Mean number (Poisson) of holes per camera and frame inside the silhouette: clothing the
    colour of the background."""
    hole_radius_px: tuple[float, float] = (5.0, 20.0)
    """Range of a hole's semi-axes (px @1080)."""
    hole_depth: tuple[float, float] = (0.4, 1.0)
    """Range of the fraction of foreground probability a hole removes."""
    shadow_prob: float = 0.8
    """Foreground probability of the shadow on the floor right under a foot: studio lights
    darken the floor near the feet and subtraction takes it for foreground."""
    shadow_radius_m: float = 0.12
    """Radius of the shadow disc on the floor around each foot point (m)."""
    shadow_fade_m: float = 0.4
    """Foot height (m) above the floor at which its shadow has faded out (linearly)."""
    shadow_offset_m: float = 0.05
    """Std of the shadow's horizontal offset from the foot (m, per noiser: the light direction)."""
    shadow_sigma_px: float = 8.0
    """Blur of the shadow's edge (px @1080): shadows are soft."""
    calib_rot_deg: float = 0.05
    """Std per axis of the written calibration's rotation error (deg): ~1 px at 1080p and 5 m,
    the reprojection error of a good wand calibration."""
    calib_trans_m: float = 0.003
    """Std per axis of the written calibration's translation error (m)."""

    def scaled(self, factor: float) -> "MatteNoise":
        """All strengths (rates, sizes, probabilities, calibration error) times ``factor``."""
        vals = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in ("edge_sigma_jitter", "hole_depth", "blob_prob"):
                vals[f.name] = v
            elif isinstance(v, tuple):
                vals[f.name] = tuple(x * factor for x in v)
            else:
                vals[f.name] = v * factor
        vals["shadow_prob"] = min(1.0, vals["shadow_prob"])
        return MatteNoise(**vals)


MATTE_PRESETS: dict[str, MatteNoise] = {
    "none": MatteNoise().scaled(0.0),
    "default": MatteNoise(),
    "harsh": MatteNoise(edge_sigma_px=6.0, edge_sigma_jitter=0.4, dilate_px=5.0, blob_rate=2.0,
                        blob_radius_px=(10.0, 60.0), blob_prob=(0.4, 1.0), hole_rate=1.5,
                        hole_radius_px=(8.0, 40.0), hole_depth=(0.5, 1.0), shadow_prob=0.8,
                        shadow_radius_m=0.3, shadow_fade_m=0.5, shadow_offset_m=0.15,
                        shadow_sigma_px=12.0, calib_rot_deg=0.2, calib_trans_m=0.01),
}
"""'none' (the identity: clean masks, exact calibration), 'default', 'harsh'."""


class MatteNoiser:
    """Applies a :class:`MatteNoise` to clean masks; holds the per-camera draws.

    Args:
        params: the error model (e.g. ``MATTE_PRESETS['default']``).
        rng: the only source of randomness; the same seed gives the same bytes.
        cams: the cameras the masks were rendered with (their sizes set the pixel scale, and
            they project the foot shadows).
    """

    def __init__(self, params: MatteNoise, rng: np.random.Generator, cams: list[Camera]):
        self.params = p = params
        self.rng = rng
        self.cams = list(cams)
        C = len(self.cams)
        self._scale = np.array([c.height / 1080.0 for c in self.cams])
        self._sigma = np.maximum(0.0, p.edge_sigma_px * (1.0 + p.edge_sigma_jitter * rng.standard_normal(C))) * self._scale
        self._dilate = p.dilate_px * rng.standard_normal(C) * self._scale
        self._shadow_offset = np.append(p.shadow_offset_m * rng.standard_normal(2), 0.0)
        rot = np.deg2rad(p.calib_rot_deg) * rng.standard_normal((C, 3))
        dt = p.calib_trans_m * rng.standard_normal((C, 3))
        self._perturbed = [c.perturbed(r, d) if (p.calib_rot_deg or p.calib_trans_m) else c
                           for c, r, d in zip(self.cams, rot, dt)]

    def perturbed_cameras(self) -> list[Camera]:
        """The calibration to write: the rendering cameras with a small per-camera pose error."""
        return list(self._perturbed)

    def _stamp(self, prob: np.ndarray, draw, bbox, sigma: float, mode: str) -> None:
        """Draw a shape into a local patch (``draw(patch, (x0, y0))``), blur it by ``sigma`` px and
        combine it into ``prob`` in place: ``'max'`` (foreground added) or ``'hole'`` (removed)."""
        H, W = prob.shape
        m = int(np.ceil(3.0 * sigma)) + 2
        x0, y0 = max(0, int(np.floor(bbox[0])) - m), max(0, int(np.floor(bbox[1])) - m)
        x1, y1 = min(W, int(np.ceil(bbox[2])) + m + 1), min(H, int(np.ceil(bbox[3])) + m + 1)
        if x1 <= x0 or y1 <= y0:
            return
        patch = np.zeros((y1 - y0, x1 - x0), np.float32)
        draw(patch, (x0, y0))
        if sigma > 0.3:
            patch = cv2.GaussianBlur(patch, (0, 0), sigma, borderType=cv2.BORDER_CONSTANT)
        view = prob[y0:y1, x0:x1]
        if mode == "max":
            np.maximum(view, patch, out=view)
        else:
            view *= 1.0 - patch

    def _ellipses(self, prob, n, radius_range, value_range, scale, sigma, mode, centers=None) -> None:
        """``n`` random filled ellipses (semi-axes ``radius_range`` x ``scale`` px, value drawn from
        ``value_range``), at ``centers`` ``(n, 2)`` (u, v) or uniformly over the image."""
        H, W = prob.shape
        for k in range(n):
            if centers is None:
                cx, cy = self.rng.uniform(0, W), self.rng.uniform(0, H)
            else:
                cx, cy = centers[k]
            ax = self.rng.uniform(*radius_range, size=2) * scale
            ang = self.rng.uniform(0.0, 180.0)
            val = float(self.rng.uniform(*value_range))
            r = float(ax.max())

            def draw(patch, origin, cx=cx, cy=cy, ax=ax, ang=ang, val=val):
                cv2.ellipse(patch, (int(round((cx - origin[0]) * 16)), int(round((cy - origin[1]) * 16))),
                            (max(1, int(round(ax[0] * 16))), max(1, int(round(ax[1] * 16)))),
                            ang, 0, 360, val, -1, cv2.LINE_8, 4)
            self._stamp(prob, draw, (cx - r, cy - r, cx + r, cy + r), sigma, mode)

    def _shadows(self, prob: np.ndarray, c: int, feet: np.ndarray, floor_z: float) -> None:
        """The feet's shadows on the floor, projected into camera ``c``, max-combined into ``prob``."""
        p, cam = self.params, self.cams[c]
        ang = np.linspace(0.0, 2 * np.pi, 32, endpoint=False)
        disc = np.stack([np.cos(ang), np.sin(ang), np.zeros_like(ang)], -1) * p.shadow_radius_m
        polys, values = [], []
        for f in feet:
            strength = p.shadow_prob * np.clip(1.0 - (f[2] - floor_z) / max(p.shadow_fade_m, 1e-9), 0.0, 1.0)
            uv, _ = cam.project(disc + np.array([f[0], f[1], floor_z]) + self._shadow_offset)
            if strength > 0 and np.all(np.isfinite(uv)):
                polys.append(uv)
                values.append(float(strength))
        if not polys:
            return
        allp = np.concatenate(polys)
        bbox = (*allp.min(0), *allp.max(0))
        if bbox[2] < 0 or bbox[3] < 0 or bbox[0] >= cam.width or bbox[1] >= cam.height:
            return

        def draw(patch, origin):
            for uv, val in zip(polys, values):
                tmp = np.zeros_like(patch)
                cv2.fillPoly(tmp, [np.round((uv - origin) * 16).astype(np.int32)], val, cv2.LINE_8, 4)
                np.maximum(patch, tmp, out=patch)
        self._stamp(prob, draw, bbox, p.shadow_sigma_px * self._scale[c], "max")

    def _boundary(self, inside: np.ndarray, sig: float, dil: float) -> np.ndarray:
        """Soft, shifted silhouette: ``Phi((signed distance + dil) / sig)`` (float32 (H, W)),
        computed on the box around the foreground where it is not 0."""
        prob = np.zeros(inside.shape, np.float32)
        rows, cols = np.flatnonzero(inside.any(1)), np.flatnonzero(inside.any(0))
        if rows.size == 0:
            return prob
        m = int(np.ceil(max(dil, 0.0) + 6.0 * sig)) + 2
        y0, y1 = max(0, rows[0] - m), min(inside.shape[0], rows[-1] + m + 1)
        x0, x1 = max(0, cols[0] - m), min(inside.shape[1], cols[-1] + m + 1)
        ins = inside[y0:y1, x0:x1]
        # signed distance to the boundary, in pixels (+ inside), half a pixel at the edge pixels
        din = cv2.distanceTransform(ins.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        dout = cv2.distanceTransform((~ins).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        sd = np.where(ins, din - 0.5, 0.5 - dout) + np.float32(dil)
        box = (sd > 0).astype(np.float32)
        if sig > 1e-3:  # the Gaussian ramp, evaluated only where it is not 0 or 1
            band = np.abs(sd) < 6.0 * sig
            box[band] = ndtr(sd[band] / sig)
        prob[y0:y1, x0:x1] = box
        return prob

    def apply(self, masks: np.ndarray, foot_points_world: np.ndarray | None = None,
              floor_z: float = 0.0) -> np.ndarray:
        """Clean body masks ``(C, H, W) uint8`` (foreground where >= 128) -> noisy mattes
        ``(C, H, W) uint8`` (foreground probability x 255).

        ``foot_points_world``: ``(F, 3)`` points of the feet in the Z-up world (m), e.g. the
        heel and toe sole points of both feet this frame (None: no shadows). Their shadows
        fall on the floor plane ``z = floor_z``.
        """
        masks = np.asarray(masks)
        if masks.ndim != 3 or masks.shape[0] != len(self.cams):
            raise ValueError(f"masks must be (C={len(self.cams)}, H, W), got {masks.shape}")
        p = self.params
        feet = np.zeros((0, 3)) if foot_points_world is None else np.asarray(foot_points_world, float).reshape(-1, 3)
        out = np.empty(masks.shape, dtype=np.uint8)
        for c in range(masks.shape[0]):
            inside = masks[c] >= 128
            s, sig, dil = self._scale[c], self._sigma[c], self._dilate[c]
            prob = self._boundary(inside, sig, dil) if (sig > 0.0 or dil != 0.0) else inside.astype(np.float32)
            n_holes = self.rng.poisson(p.hole_rate)
            fg = np.flatnonzero(inside)
            if n_holes and fg.size:
                pick = fg[self.rng.integers(0, fg.size, n_holes)]
                centers = np.stack([pick % inside.shape[1], pick // inside.shape[1]], -1).astype(float)
                self._ellipses(prob, n_holes, p.hole_radius_px, p.hole_depth, s, sig, "hole", centers)
            if len(feet) and p.shadow_prob > 0:
                self._shadows(prob, c, feet, floor_z)
            n_blobs = self.rng.poisson(p.blob_rate)
            if n_blobs:
                self._ellipses(prob, n_blobs, p.blob_radius_px, p.blob_prob, s, sig, "max")
            out[c] = np.round(np.clip(prob, 0.0, 1.0) * 255.0).astype(np.uint8)
        return out
