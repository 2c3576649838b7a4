"""A generated subject's visible body: the Anny mesh (:mod:`totalcap.sim.studio.body_mesh`) fitted
to its :class:`totalcap.sim.studio.humanoid.BodyShape`, posed from the humanoid's MuJoCo data and
rasterized on every camera (:func:`totalcap.sim.studio.mesh_render.rasterize_silhouette`).

* :func:`subject_shape` is subject ``S{n}``'s :class:`totalcap.sim.studio.humanoid.BodyShape`
  (the generator's ``subject_shape``).
* :func:`subject_body` fits subject ``S{n}``'s mesh (``cfg.body == 'mesh'``; None for the capsule
  mannequin): a named shape from its skeleton, mass and sex alone; a random subject with a
  phenotype drawn from its seed (:func:`draw_phenotype`) as the fit's prior.
* :func:`body_record` is the manifest's ``subjects.S{n}.body``.
* :func:`mesh_masks` rasterizes the posed body (and a garment layer's surfaces) on the cameras;
  :class:`MeshSilhouettes` does it from a frame's ``MjData`` with :class:`SilhouetteRenderer`'s
  ``render`` / ``close``, so that the frame loop of :mod:`totalcap.sim.studio.generate` and its
  matte noise are the same for both bodies.

The humanoid's bodies have identity rest frames (:func:`totalcap.sim.studio.humanoid.build_humanoid`
adds every body with ``quat = 1``), so ``data.xquat`` of a joint's body is the joint's global
rotation relative to the T-pose, what :meth:`totalcap.sim.studio.body_mesh.BodyMesh.pose` takes,
and ``data.xpos`` of the root body is the root joint's position.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, replace
from functools import lru_cache

import numpy as np

from totalcap.sim.core.camera import Camera

BODY_CHOICES = ("mesh", "capsules")
"""Values of ``GenerateConfig.body`` / ``generate --body``."""

ADULT_PRIOR_RANGE = {"age": (0.62, 0.95), "muscle": (0.1, 0.9), "weight": (0.1, 0.9), "proportions": (0.1, 0.9)}
"""Uniform ranges of the drawn phenotype (Anny's parameters; age 0.62-0.95 spans young to older
adults). ``gender`` is drawn in 0-0.3 for a male and 0.7-1 for a female subject."""

_CACHE: dict[tuple, object] = {}


def check_body(body: str) -> str:
    """``body`` if it is one of :data:`BODY_CHOICES`, else a UserError naming the choices."""
    from totalcap.sim.core.errors import UserError

    if body not in BODY_CHOICES:
        raise UserError(f"--body: expected one of {', '.join(BODY_CHOICES)}, got {body!r}")
    return body


def draw_phenotype(rng: np.random.Generator, sex: str) -> dict[str, float]:
    """A random adult phenotype (Anny's parameters in [0, 1]) for a subject of ``sex``:
    ``gender`` on the sex's side (see :data:`ADULT_PRIOR_RANGE`), the others uniform over it."""
    lo, hi = (0.0, 0.3) if sex == "male" else (0.7, 1.0)
    out = {"gender": float(rng.uniform(lo, hi))}
    for k, (a, b) in ADULT_PRIOR_RANGE.items():
        out[k] = float(rng.uniform(a, b))
    return out


def _named_shapes() -> list:
    from totalcap.sim.studio.humanoid import SUBJECT_SHAPES

    return [s for n, s in SUBJECT_SHAPES.items() if n != "default"]


def is_named(subject_index: int) -> bool:
    """Whether subject ``S{subject_index}`` takes a named shape (see :func:`subject_shape`)."""
    return subject_index <= len(_named_shapes())


def subject_seed(cfg, subject_index: int) -> np.random.SeedSequence:
    """``SeedSequence([cfg.seed, subject_index])``: the subject's seed (the generator's
    ``shard_seed(cfg, subject_index)``); child 0 draws the shape, child 1 the phenotype prior,
    child 2 the garments."""
    return np.random.SeedSequence([int(cfg.seed), int(subject_index)])


def subject_shape(cfg, subject_index: int):
    """The :class:`totalcap.sim.studio.humanoid.BodyShape` of subject ``S{subject_index}`` of
    ``cfg`` (a ``GenerateConfig``): the first ones the named shapes of
    :data:`totalcap.sim.studio.humanoid.SUBJECT_SHAPES` (without 'default'), renamed
    ``S{n}_<name>``; the rest :func:`totalcap.sim.studio.humanoid.random_shape` drawn from
    :func:`subject_seed`'s child 0, named ``S{n}_random``."""
    from totalcap.sim.studio.humanoid import random_shape

    named = _named_shapes()
    if subject_index <= len(named):
        return replace(named[subject_index - 1], name=f"S{subject_index}_{named[subject_index - 1].name}")
    rng = np.random.default_rng(subject_seed(cfg, subject_index).spawn(1)[0])
    return random_shape(rng, name=f"S{subject_index}_random")


def subject_prior(cfg, subject_index: int) -> dict[str, float] | None:
    """The phenotype prior of subject ``S{subject_index}``: None for a named shape, else
    :func:`draw_phenotype` seeded from :func:`subject_seed`'s child 1 (the shape draws from child 0)."""
    if is_named(subject_index):
        return None
    rng = np.random.default_rng(subject_seed(cfg, subject_index).spawn(2)[1])
    return draw_phenotype(rng, subject_shape(cfg, subject_index).sex)


def subject_body(cfg, subject_index: int):
    """The :class:`totalcap.sim.studio.body_mesh.BodyMesh` of subject ``S{subject_index}`` of
    ``cfg`` (None when ``cfg.body == 'capsules'``): fitted to the subject's skeleton, mass and sex
    (:func:`totalcap.sim.studio.body_mesh.fit_phenotype`), with :func:`subject_prior`. Deterministic;
    cached per process by the shape and the prior (a fit takes 1-2 s of CPU)."""
    from totalcap.sim.studio.body_mesh import fit_phenotype

    if check_body(getattr(cfg, "body", "mesh")) == "capsules":
        return None
    shape = subject_shape(cfg, subject_index)
    prior = subject_prior(cfg, subject_index)
    key = (json.dumps(asdict(shape), sort_keys=True), json.dumps(prior, sort_keys=True))
    if key not in _CACHE:
        _CACHE[key] = fit_phenotype(shape.skeleton(), shape.mass, shape.sex, prior=prior)
    return _CACHE[key]


def subject_garment(cfg, subject_index: int):
    """The :class:`totalcap.sim.studio.garments.GarmentSpec` of subject ``S{subject_index}``: None for
    the capsule mannequin or without garments (``cfg.garments`` False), else
    :func:`totalcap.sim.studio.garments.sample_garment` for the subject's sex, seeded from
    :func:`subject_seed`'s child 2."""
    if check_body(getattr(cfg, "body", "mesh")) == "capsules" or not getattr(cfg, "garments", True):
        return None
    return seeded_garment(int(cfg.seed), subject_index, subject_shape(cfg, subject_index).sex)


def seeded_garment(seed: int, subject_index: int, sex: str | None = None):
    """:func:`totalcap.sim.studio.garments.sample_garment` for ``sex``, seeded from child 2 of
    ``SeedSequence([seed, subject_index])`` (:func:`subject_seed`): the garment of that subject."""
    from totalcap.sim.studio.garments import sample_garment

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(subject_index)]).spawn(3)[2])
    return sample_garment(rng, sex)


def subject_humanoid_overrides(cfg, subject_index: int, inertials: bool) -> dict:
    """Keyword arguments of :func:`totalcap.sim.studio.humanoid.compile_humanoid` for subject
    ``S{subject_index}``: none for the capsule mannequin; with the mesh body the IMU sites on its
    skin and, with ``inertials`` (physics playback), the masses and inertias of its segments
    (:func:`totalcap.sim.studio.body_physics.humanoid_overrides`). Cached per process."""
    from totalcap.sim.studio.body_physics import humanoid_overrides

    body = subject_body(cfg, subject_index)
    if body is None:
        return {}
    key = ("overrides", id(body), bool(inertials))
    if key not in _CACHE:
        shape = subject_shape(cfg, subject_index)
        _CACHE[key] = humanoid_overrides(body, shape, body.skeleton, inertials=inertials)
    return _CACHE[key]


@lru_cache(maxsize=None)
def body_model_id() -> str:
    """``'anny-derived:body_anny.npz@<first 16 hex of its sha256>'``: the shipped body data."""
    from totalcap.sim.studio.body_mesh import DEFAULT_BODY_DATA

    digest = hashlib.sha256(DEFAULT_BODY_DATA.read_bytes()).hexdigest()
    return f"anny-derived:{DEFAULT_BODY_DATA.name}@{digest[:16]}"


def body_record(cfg, subject_index: int, garment=None) -> dict | None:
    """The manifest's ``subjects.S{n}.body`` (None for capsules): ``model`` (:func:`body_model_id`),
    ``phenotype`` (the fitted Anny parameters), ``garment`` (the garment spec's ``to_json()`` or
    None), ``height_m`` (the rest mesh's top above its sole), ``mass_kg`` (the subject's),
    ``volume_l`` (the naked rest mesh's volume) and ``fit``: the drawn ``prior`` of a random
    subject (None for a named shape) and the ``girth`` factor of the fit."""
    body = subject_body(cfg, subject_index)
    if body is None:
        return None
    return mesh_body_record(body, subject_shape(cfg, subject_index).mass, subject_prior(cfg, subject_index),
                            garment)


def mesh_body_record(body, mass_kg: float, prior: dict | None = None, garment=None) -> dict:
    """The record of a fitted mesh ``body`` (:func:`body_record`'s fields) for a subject of ``mass_kg``
    fitted with the phenotype ``prior`` (None: none) and dressed in ``garment`` (a GarmentSpec or None)."""
    z = body.rest_vertices[:, 2]
    return {
        "model": body_model_id(),
        "phenotype": {k: float(v) for k, v in sorted(body.phenotype.items())},
        "garment": None if garment is None else garment.to_json(),
        "height_m": float(z.max() - z.min()),
        "mass_kg": float(mass_kg),
        "volume_l": body.volume_l(),
        "fit": {"prior": prior, "girth": float(body.girth)},
    }


def mesh_masks(cams: list[Camera], body, garment_layer, global_quat: np.ndarray, root: np.ndarray) -> np.ndarray:
    """``(C, H, W) bool`` silhouettes on ``cams`` (all the same size) of ``body`` (a
    :class:`totalcap.sim.studio.body_mesh.BodyMesh`) posed by ``global_quat (J, 4)`` (w x y z, the
    skeleton's joints, relative to its rest pose) and ``root (3,)`` (m, the root joint).

    ``garment_layer`` None draws the naked body (a closed surface: front faces only). Otherwise
    the surfaces its ``step(global_quat, root, vertices)`` returns, ``[(vertices (N, 3), faces
    (F, 3), two_sided)]``, are drawn instead of the body (a
    :class:`totalcap.sim.studio.garments.GarmentLayer`'s clothed body contains the naked one);
    a two-sided surface is drawn with both windings."""
    from totalcap.sim.studio.mesh_render import rasterize_silhouette

    gq = np.asarray(global_quat, float)
    root = np.asarray(root, float)
    verts = body.pose(gq[None], root[None])[0]
    surfaces = [(verts, body.faces, False)] if garment_layer is None else list(garment_layer.step(gq, root, verts))
    if len({(c.height, c.width) for c in cams}) != 1:
        raise ValueError("mesh_masks: the cameras differ in size")
    out = np.zeros((len(cams), cams[0].height, cams[0].width), bool)
    for c, cam in enumerate(cams):
        for v, f, two_sided in surfaces:
            f = np.asarray(f)
            out[c] |= rasterize_silhouette(cam, v, f)
            if two_sided:
                out[c] |= rasterize_silhouette(cam, v, f[:, ::-1])
    return out


class MeshSilhouettes:
    """The mesh body's clean masks from a frame's ``MjData``, in place of
    :class:`totalcap.sim.studio.render.SilhouetteRenderer` (same ``render(data)`` -> ``(C, H, W)
    uint8`` in {0, 255}, same ``close()``).

    Args:
        hum: the compiled :class:`totalcap.sim.studio.humanoid.Humanoid` whose data is rendered.
        cams: the cameras (true calibration, lens term included).
        body: the subject's :class:`totalcap.sim.studio.body_mesh.BodyMesh` (on ``hum.skeleton``).
        garment_layer: None or a garment layer (see :func:`mesh_masks`).
    """

    def __init__(self, hum, cams: list[Camera], body, garment_layer=None):
        sk = hum.skeleton
        if sk.names != body.skeleton.names or not np.allclose(sk.offsets, body.skeleton.offsets):
            raise ValueError("MeshSilhouettes: the body is fitted to another skeleton than the humanoid's")
        self.hum, self.cams, self.body, self.garment_layer = hum, list(cams), body, garment_layer
        # each skeleton joint's MuJoCo body: its own, or (an end site) its parent's
        ids = []
        for j, n in enumerate(sk.names):
            while n not in hum.body_ids:
                j = sk.parents[j]
                n = sk.names[j]
            ids.append(hum.body_ids[n])
        self._bodies = np.array(ids)
        self._root = hum.body_ids[sk.names[0]]

    def global_pose(self, data) -> tuple[np.ndarray, np.ndarray]:
        """``global_quat (J, 4)`` (w x y z) and ``root (3,)`` of the skeleton's joints in ``data``."""
        return np.array(data.xquat[self._bodies]), np.array(data.xpos[self._root])

    def render(self, data) -> np.ndarray:
        gq, root = self.global_pose(data)
        m = mesh_masks(self.cams, self.body, self.garment_layer, gq, root)
        return m.astype(np.uint8) * np.uint8(255)

    def close(self) -> None:
        """Nothing to free (kept for the renderer's interface)."""
