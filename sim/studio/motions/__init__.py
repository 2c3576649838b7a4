"""The procedural motion library: walking, range of motion, random smooth ("freestyle"), acting.

Every generator has the signature ``(skeleton, rng: np.random.Generator, seconds, **params) -> Motion``,
produces 60 fps, works on any TotalCapture-topology skeleton (:func:`totalcap.sim.core.topology.default_skeleton` at any
height or proportions), uses only the ``rng`` it is given, and starts with a ~1 s T-pose hold (the IMU
calibration pose) followed by a smooth blend into the motion. Conventions: metres, seconds, Z up,
quaternions w x y z (:mod:`totalcap.sim.core.conventions`).

* :func:`walking` — planned footsteps, ankle trajectories, pelvis, two-bone leg IK; bouts with
  starts, stops and turns; arm swing; feet fixed in stance.
* :func:`range_of_motion` — one joint axis at a time out to near its limits and back.
* :func:`random_smooth` — random keyframes inside the joint limits, limbs kept out of the torso and
  apart, the body moving about its supporting foot.
* :func:`acting` — upper-body gestures over a few slow steps and turns.

:func:`library` names them like TotalCapture sequences. :func:`extra_library` holds the motions
where real motion is thin (:mod:`totalcap.sim.studio.motions.extra`: crouching, kneeling, jumping,
turning on the spot, arm work above the head, sitting on the floor), apart from the library.
"""
from __future__ import annotations

import zlib

import numpy as np

from totalcap.sim.core.motion import Motion
from totalcap.sim.core.skeleton import Skeleton
from totalcap.sim.studio.motions.acting import acting
from totalcap.sim.studio.motions.freestyle import random_smooth
from totalcap.sim.studio.motions.rom import range_of_motion
from totalcap.sim.studio.motions.walking import walking

GENERATORS = {"rom": range_of_motion, "walking": walking, "freestyle": random_smooth, "acting": acting}
"""TotalCapture sequence type -> generator."""

from totalcap.sim.studio.motions.extra import EXTRA_GENERATORS  # noqa: E402  crouch, kneel, jump, turn, ...

EXTRA_NAMES = tuple(f"{kind}{k}" for kind in EXTRA_GENERATORS for k in (1, 2))
"""The sequences of :func:`extra_library` ('crouch1', 'crouch2', 'kneel1', ...): motions outside the
TotalCapture sequence types, not part of :func:`library` (``generate --motions procedural-extra``)."""


def sequence_rng(seed: int, name: str) -> np.random.Generator:
    """The generator's rng for sequence ``name`` under ``seed``: different per name, same for the same pair
    (``SeedSequence([seed, crc32(name)])``; stable across Python runs, unlike ``hash``)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(name.encode())]))


def library(seed: int, seconds: float, skeleton: Skeleton | None = None, names=None) -> dict[str, Motion]:
    """The procedural library: ``{'rom1'..'rom3', 'walking1'..'walking3', 'freestyle1'..'freestyle3',
    'acting1'..'acting3': Motion}``, each ``seconds`` long at 60 fps on ``skeleton`` (default
    ``totalcap.sim.core.topology.default_skeleton(1.75)``). The same seed gives identical arrays; each sequence depends
    only on (seed, its name), so ``names`` (a subset) gives the same motions as the full library."""
    if skeleton is None:
        from totalcap.sim.core.topology import default_skeleton

        skeleton = default_skeleton(1.75)
    out = {}
    for kind, gen in GENERATORS.items():
        for k in (1, 2, 3):
            name = f"{kind}{k}"
            if names is not None and name not in names:
                continue
            m = gen(skeleton, sequence_rng(seed, name), float(seconds), name=name)
            m.meta.update({"seed": int(seed), "sequence": name})
            out[name] = m
    return out


def extra_library(seed: int, seconds: float, skeleton: Skeleton | None = None, names=None) -> dict[str, Motion]:
    """The extra sequences :data:`EXTRA_NAMES` (or the subset ``names``) like :func:`library`: each
    ``seconds`` long at 60 fps on ``skeleton``, drawn with :func:`sequence_rng` of (seed, its name)."""
    if skeleton is None:
        from totalcap.sim.core.topology import default_skeleton

        skeleton = default_skeleton(1.75)
    out = {}
    for name in EXTRA_NAMES:
        if names is not None and name not in names:
            continue
        gen = EXTRA_GENERATORS[name.rstrip("0123456789")]
        m = gen(skeleton, sequence_rng(seed, name), float(seconds), name=name)
        m.meta.update({"seed": int(seed), "sequence": name})
        out[name] = m
    return out


__all__ = ["library", "extra_library", "EXTRA_GENERATORS", "EXTRA_NAMES", "walking", "range_of_motion", "random_smooth", "acting", "GENERATORS", "sequence_rng"]
