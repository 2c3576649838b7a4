"""totalcap.estimator — the Total Capture estimator (PVH → 3D CNN, IMU → FK, TSP LSTMs, fusion)."""
from totalcap import sim as _sim  # noqa: F401  (sets the headless rendering default)

__version__ = _sim.__version__
