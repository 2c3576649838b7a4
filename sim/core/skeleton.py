"""Skeletons and the project's one forward kinematics (numpy and torch).

A :class:`Skeleton` is a joint tree: names, parent indices (``-1`` for the root,
parents always before children) and rest offsets. Conventions (see
:mod:`totalcap.sim.core.conventions`): metres, Z up, quaternions w x y z, column vectors.

* ``offsets[j]`` is joint ``j``'s position in its parent's frame at rest, in
  metres. Local frames are aligned with the world in the rest pose (BVH style),
  so a pose with every local rotation the identity is the rest pose.
* A motion is a root translation ``(T, 3)`` (the root joint's world position)
  plus local rotations ``(T, J, 4)``:
  ``G_j = G_parent(j) ⊗ L_j`` and ``p_j = p_parent(j) + G_parent(j) · offsets[j]``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from totalcap.sim.core import conventions as cv


@dataclass(frozen=True)
class Skeleton:
    """A joint tree.

    Attributes:
        names: joint names, unique, length ``J``.
        parents: ``(J,)`` int, parent index, ``-1`` for the root (only joint 0);
            ``parents[j] < j``.
        offsets: ``(J, 3)`` float, rest offset of each joint in its parent frame,
            metres (the root's offset is its rest position).
        end_sites: names of joints that are BVH ``End Site`` leaves (no channels).
    """

    names: tuple[str, ...]
    parents: np.ndarray
    offsets: np.ndarray
    end_sites: frozenset[str] = field(default_factory=frozenset)

    def __post_init__(self):
        names = tuple(self.names)
        object.__setattr__(self, "names", names)
        parents = np.asarray(self.parents, dtype=int)
        offsets = np.asarray(self.offsets, dtype=float)
        object.__setattr__(self, "parents", parents)
        object.__setattr__(self, "offsets", offsets)
        object.__setattr__(self, "end_sites", frozenset(self.end_sites))
        J = len(names)
        if len(set(names)) != J:
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"duplicate joint names: {dup}")
        if parents.shape != (J,) or offsets.shape != (J, 3):
            raise ValueError(f"parents {parents.shape} / offsets {offsets.shape} do not match {J} names")
        if J == 0 or parents[0] != -1 or np.any(parents[1:] < 0) or np.any(parents[1:] >= np.arange(1, J)):
            raise ValueError("parents must list the root first (-1) and every parent before its children")

    # -- lookups ---------------------------------------------------------
    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of joint ``name`` (KeyError naming the joint if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r} in skeleton") from None

    def children(self, j: int) -> list[int]:
        return [int(c) for c in np.nonzero(self.parents == j)[0]]

    def bone_lengths(self) -> np.ndarray:
        """``(J,)`` length of the offset of each joint from its parent (0 for the root)."""
        L = np.linalg.norm(self.offsets, axis=1)
        L[0] = 0.0
        return L

    def rest_positions(self) -> np.ndarray:
        """``(J, 3)`` world positions in the rest pose with the root at its offset."""
        p = np.zeros((self.num_joints, 3))
        for j, par in enumerate(self.parents):
            p[j] = self.offsets[j] if par < 0 else p[par] + self.offsets[j]
        return p

    def height(self) -> float:
        """Extent of the rest pose along its up axis guess: the largest bounding-box side."""
        p = self.rest_positions()
        return float(np.max(p.max(0) - p.min(0)))

    def subset(self, keep: list[str]) -> "Skeleton":
        """The skeleton restricted to the joints ``keep`` (a joint's offset is summed
        over dropped joints in between; the rest pose must be world-aligned, as here)."""
        keep_idx = [self.index(n) for n in keep]
        keep_set = set(keep_idx)
        rest = self.rest_positions()
        parents, offsets = [], []
        for j in keep_idx:
            p = self.parents[j]
            while p >= 0 and p not in keep_set:
                p = self.parents[p]
            if p < 0 and j != keep_idx[0]:
                raise ValueError(f"joint {self.names[j]!r} has no kept ancestor")
            parents.append(-1 if p < 0 else keep_idx.index(p))
            offsets.append(rest[j] if p < 0 else rest[j] - rest[p])
        return Skeleton(tuple(self.names[j] for j in keep_idx), np.array(parents), np.array(offsets),
                        frozenset(n for n in self.end_sites if n in keep))

    def with_offsets(self, offsets: np.ndarray) -> "Skeleton":
        return Skeleton(self.names, self.parents, np.asarray(offsets, float), self.end_sites)


def forward_kinematics(skel: Skeleton, root_pos: np.ndarray, local_quat: np.ndarray,
                       offsets: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The project's forward kinematics (numpy).

    Args:
        skel: the joint tree.
        root_pos: ``(T, 3)`` root joint world position, metres.
        local_quat: ``(T, J, 4)`` local rotations, w x y z (``G_j = G_parent ⊗ L_j``;
            the root's local rotation is its global one).
        offsets: optional ``(J, 3)`` or ``(T, J, 3)`` offsets overriding ``skel.offsets``.

    Returns:
        ``positions (T, J, 3)`` metres and ``global_quat (T, J, 4)`` w x y z.
    """
    root_pos = np.asarray(root_pos, dtype=float)
    local_quat = np.asarray(local_quat, dtype=float)
    T, J = local_quat.shape[:2]
    if local_quat.shape != (T, skel.num_joints, 4) or root_pos.shape != (T, 3):
        raise ValueError(f"expected root_pos (T,3) and local_quat (T,{skel.num_joints},4); "
                         f"got {root_pos.shape} and {local_quat.shape}")
    off = skel.offsets if offsets is None else np.asarray(offsets, float)
    off = np.broadcast_to(off, (T, J, 3))
    gq = np.empty_like(local_quat)
    pos = np.empty((T, J, 3))
    for j, p in enumerate(skel.parents):
        if p < 0:
            gq[:, j] = local_quat[:, j]
            pos[:, j] = root_pos
        else:
            gq[:, j] = cv.quat_mul(gq[:, p], local_quat[:, j])
            pos[:, j] = pos[:, p] + cv.quat_rotate(gq[:, p], off[:, j])
    return pos, gq


def local_from_global(skel: Skeleton, global_quat: np.ndarray) -> np.ndarray:
    """Inverse of the rotation part of FK: ``L_j = G_parent⁻¹ ⊗ G_j``; ``(T, J, 4)`` w x y z."""
    g = np.asarray(global_quat, dtype=float)
    loc = np.empty_like(g)
    for j, p in enumerate(skel.parents):
        loc[:, j] = g[:, j] if p < 0 else cv.quat_mul(cv.quat_conj(g[:, p]), g[:, j])
    return loc


def forward_kinematics_torch(parents, offsets, root_pos, local_rotmat):
    """The same forward kinematics on torch tensors with rotation matrices (differentiable).

    Args:
        parents: sequence of ``J`` parent indices (``-1`` root, parents first).
        offsets: ``(J, 3)`` or ``(B, J, 3)`` tensor, metres.
        root_pos: ``(B, 3)`` tensor.
        local_rotmat: ``(B, J, 3, 3)`` local rotation matrices (column vectors).

    Returns:
        ``positions (B, J, 3)`` and ``global_rotmat (B, J, 3, 3)``.
    """
    import torch

    B, J = local_rotmat.shape[:2]
    off = offsets.expand(B, J, 3) if offsets.dim() == 2 else offsets
    G = [None] * J
    P = [None] * J
    for j, p in enumerate(list(parents)):
        if p < 0:
            G[j] = local_rotmat[:, j]
            P[j] = root_pos
        else:
            G[j] = G[p] @ local_rotmat[:, j]
            P[j] = P[p] + (G[p] @ off[:, j, :, None])[..., 0]
    return torch.stack(P, 1), torch.stack(G, 1)
