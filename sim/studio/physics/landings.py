"""Landings and touchdowns of a playback's feet, per frame: what :meth:`PhysicsLog.summary
<totalcap.sim.studio.physics.playback.PhysicsLog.summary>` counts (``landings``,
``extra_touchdowns``) and where the heel-strike diagnostics look for peaks."""
from __future__ import annotations

import numpy as np


CONTACT_HEIGHT_M = 0.01
"""A simulated foot point this close to the floor (m) counts as on it for ``foot_skate_mm``."""

SWING_HEIGHT_M = 0.02
"""A reference foot whose lowest point is higher than this (m) is in the air for :func:`reference_landings`."""


def touchdowns(contact: np.ndarray, min_air: int = 6) -> np.ndarray:
    """Frames where a foot lands: ``contact (T,)`` bool (the foot touches the floor) turns on
    after at least ``min_air`` frames off (a heel rocking onto the toe is not a new landing)."""
    c = np.asarray(contact, bool)
    on = np.flatnonzero(~c[:-1] & c[1:]) + 1
    off = np.concatenate([[0], np.cumsum(~c)])          # frames off the floor before each frame
    return np.array([i for i in on if off[i] - off[max(i - min_air, 0)] >= min(min_air, i)], int)


def reference_landings(low: np.ndarray, min_air: int = 6, on: float = CONTACT_HEIGHT_M,
                       swing: float = SWING_HEIGHT_M) -> np.ndarray:
    """Frames where a reference foot lands, one per step: its lowest point ``low (T,)`` (m above
    the floor) comes within ``on`` of the floor after a swing, at least ``min_air`` frames higher
    than ``swing`` since it was last within ``on``. A foot that hovers a few millimetres or
    rocks in stance does not land again (the simulated foot's contact flag may flicker there)."""
    out, air, down = [], 0, True
    for i, z in enumerate(np.asarray(low, float)):
        if z < on:
            if not down and air >= min_air:
                out.append(i)
            down, air = True, 0
        elif z > swing:
            down = False
            air += 1
    return np.array(out, int)


def landing_windows(landings: np.ndarray, contact: np.ndarray, window: int = 3, lag: int = 10) -> list[tuple[int, int]]:
    """Frame spans ``[start, stop)`` around each reference landing (:func:`reference_landings`)
    in which to look for its heel-strike peak: from ``window`` frames before it to ``window``
    frames after the simulated foot's first contact (``contact (T,)`` bool) within ``lag``
    frames of it (the simulated foot trails the reference by the tracking delay); landings
    whose span leaves the clip are dropped."""
    c = np.asarray(contact, bool)
    T = len(c)
    out = []
    for i in np.asarray(landings, int):
        j = next((j for j in range(max(i - window, 0), min(i + lag, T)) if c[j]), i)
        a, b = i - window, max(i, j) + window + 1
        if a >= 0 and b <= T:
            out.append((int(a), int(b)))
    return out

