"""totalcap.sim — the simulated studio: skeletons, BVH, the humanoid, IMUs, cameras, datasets.

Conventions are in :mod:`totalcap.sim.core.conventions` (metres, seconds, radians, Z up,
quaternions w x y z, column-vector rotations). ``sim`` never imports ``estimator``.
"""
import os as _os

# Headless rendering by default; a user's own MUJOCO_GL wins.
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
