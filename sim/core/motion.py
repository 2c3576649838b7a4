"""A motion: a skeleton plus per-frame root translation and local rotations.

Conventions (:mod:`totalcap.sim.core.conventions`): metres, seconds, Z up, quaternions w x y z.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from totalcap.sim.core.skeleton import Skeleton, forward_kinematics


@dataclass(frozen=True)
class Motion:
    """Attributes:
        skeleton: the joint tree (offsets in metres, Z up, world-aligned rest frames).
        root_pos: ``(T, 3)`` root joint world position, metres.
        local_quat: ``(T, J, 4)`` local joint rotations, w x y z.
        fps: frames per second.
        name: a label (the source file stem, or the procedural generator's name).
        meta: free-form provenance (source file, detected unit and up axis, ...).
    """

    skeleton: Skeleton
    root_pos: np.ndarray
    local_quat: np.ndarray
    fps: float
    name: str = "motion"
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        rp = np.asarray(self.root_pos, float)
        lq = np.asarray(self.local_quat, float)
        object.__setattr__(self, "root_pos", rp)
        object.__setattr__(self, "local_quat", lq)
        T = lq.shape[0]
        if lq.shape != (T, self.skeleton.num_joints, 4) or rp.shape != (T, 3):
            raise ValueError(f"motion {self.name!r}: root_pos {rp.shape} / local_quat {lq.shape} do not match "
                             f"a skeleton of {self.skeleton.num_joints} joints")
        if not self.fps > 0:
            raise ValueError(f"motion {self.name!r}: fps must be positive, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return self.local_quat.shape[0]

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    def fk(self) -> tuple[np.ndarray, np.ndarray]:
        """Global joint positions ``(T, J, 3)`` metres and rotations ``(T, J, 4)`` w x y z."""
        return forward_kinematics(self.skeleton, self.root_pos, self.local_quat)

    def slice(self, start: int, stop: int | None = None) -> "Motion":
        return replace(self, root_pos=self.root_pos[start:stop], local_quat=self.local_quat[start:stop])
