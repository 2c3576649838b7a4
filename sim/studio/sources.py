"""One loader for the motions the studio plays: procedural ones by name, or mocap files.

:func:`load_motion` turns a *source* into a Motion prepared for a humanoid's skeleton (60 fps or
``fps``, on the floor): the CLI (``generate``, ``inspect``), the scripts and the benchmarks all
load their motions through it. Conventions: metres, seconds, Z up, quaternions w x y z.
"""
from __future__ import annotations

import os

import numpy as np

from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton

PROCEDURAL = "procedural:"
"""Prefix of a procedural source: ``procedural:walking1`` (a library sequence) or
``procedural:walking`` (the generator itself)."""


def load_motion(source, skeleton: Skeleton, *, seed: int = 0, seconds: float = 8.0, fps: float = 60.0,
                joint_map: dict | None = None, draw_on: Skeleton | None = None, ground_contact=None, **params):
    """``(motion, report)``: ``source`` as a Motion on ``skeleton`` at ``fps``.

    Sources:

    - ``'procedural:NAME'`` with NAME a sequence of the library (``walking1``, ``rom2``, ...):
      :func:`totalcap.sim.studio.motions.library` of ``seed`` and ``seconds`` (the extra sequences
      ``crouch1``, ``kneel2``, ... :func:`totalcap.sim.studio.motions.extra_library`); NAME a generator
      kind (``walking``, ``rom``, ``freestyle``, ``acting``): that generator with the rng
      ``np.random.default_rng(seed)``, ``seconds`` and ``params`` (e.g. ``stops=False``). The
      motion is drawn on ``draw_on`` (default ``skeleton``) and retargeted onto ``skeleton``
      (:func:`totalcap.sim.studio.retarget.prepare_motion`) only where that skeleton differs
      or ``fps`` is not the library's 60; ``report`` is None when it is not.
    - a BVH file or an AMC motion (a path, ``str`` or ``os.PathLike``): read
      (:func:`totalcap.sim.formats.asf_amc.read_motion_file`: an AMC's skeleton is the ASF beside
      it) and prepared with ``joint_map``.
    - a :class:`~totalcap.sim.core.motion.Motion` (e.g. a BVH read with other units or axes):
      prepared with ``joint_map``.

    A mocap source (a file or a Motion) is cleaned first
    (:func:`totalcap.sim.studio.source_cleaning.clean_source`: reference frames, NaN, held and
    outlier frames, teleports; the findings in ``motion.meta['source_cleaning']``) and, with
    ``ground_contact`` a :class:`~totalcap.sim.studio.humanoid.Humanoid` of ``skeleton``, its stance
    feet are planted on that humanoid's floor
    (:func:`totalcap.sim.studio.ground_contact.plant_motion`, ``motion.meta['ground_contact']``).
    Procedural motions are neither: they are drawn clean, with their feet on the floor.

    ``report`` is the :class:`~totalcap.sim.studio.retarget.RetargetReport` of the preparation.
    Raises ValueError for an unknown procedural name; the BVH reader's errors for a bad file.
    """
    from totalcap.sim.studio.retarget import prepare_motion

    if isinstance(source, str) and source.startswith(PROCEDURAL):
        m = _procedural(source[len(PROCEDURAL):], draw_on or skeleton, seed, seconds, params)
        same = m.skeleton.names == skeleton.names and np.allclose(m.skeleton.offsets, skeleton.offsets)
        if same and abs(m.fps - fps) <= 1e-9:
            return m, None
        return prepare_motion(m, skeleton, joint_map, fps=fps, clean=False)
    if isinstance(source, (str, os.PathLike)) and not isinstance(source, Motion):
        from totalcap.sim.formats.asf_amc import read_motion_file

        source = read_motion_file(source)     # BVH, or AMC with the ASF beside it
    if isinstance(source, Motion):
        m, rep = prepare_motion(source, skeleton, joint_map, fps=fps)
        if ground_contact is not None:
            from totalcap.sim.studio.ground_contact import plant_motion

            m = plant_motion(ground_contact, m)
        return m, rep
    raise TypeError(f"a motion source is 'procedural:NAME', a BVH path or a Motion, not {type(source).__name__}")


def _procedural(name: str, skeleton: Skeleton, seed: int, seconds: float, params: dict) -> Motion:
    """The library sequence ``name`` (``walking1``) or generator ``name`` (``walking``) on ``skeleton``."""
    from totalcap.sim.studio.motions import EXTRA_GENERATORS, EXTRA_NAMES, GENERATORS, extra_library, library

    gens = {**GENERATORS, **EXTRA_GENERATORS}
    if name in gens:
        return gens[name](skeleton, np.random.default_rng(seed), seconds=float(seconds), **params)
    if name in EXTRA_NAMES and not params:
        return extra_library(seed, float(seconds), skeleton, names=[name])[name]
    names = [f"{kind}{k}" for kind in GENERATORS for k in (1, 2, 3)] + list(EXTRA_NAMES)
    if name not in names or params:
        raise ValueError(f"procedural motion {name!r}: expected one of {', '.join(names)} or a generator "
                         f"({', '.join(gens)}){'; parameters go to a generator' if params else ''}")
    return library(seed, float(seconds), skeleton, names=[name])[name]
