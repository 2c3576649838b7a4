"""totalcap.estimator — the Total Capture estimator (PVH → 3D CNN, IMU → FK, TSP LSTMs, fusion).

The names in ``__all__`` are the public API: the classes and functions below, and the
submodules (``evaluate``, ``pvh``, ``train``, …), which keep their names (so the function
:func:`totalcap.estimator.evaluate.evaluate` is reached through its module)::

    from totalcap.estimator import TotalCaptureModel, evaluate
    doc = evaluate.evaluate("data", TotalCaptureModel.load("bundled"), split="test", log=None)
    evaluate.print_report(doc)

Everything is loaded on first use (torch is imported only then), so ``import totalcap.estimator``
is cheap.
"""
from __future__ import annotations

from totalcap import sim as _sim  # noqa: F401  (sets the headless rendering default)

from totalcap.sim.core.lazy import lazy_exports

__version__ = _sim.__version__

_EXPORTS = {
    # the model and the table
    "TotalCaptureModel": "model", "EstimatorConfig": "model", "SequenceOutput": "model",
    "run_sequence": "model",
    "print_report": "evaluate", "summarize": "evaluate", "select_sequences": "evaluate",
    "joint_errors": "metrics", "mpjpe_mm": "metrics", "format_table": "metrics", "ROWS": "metrics",
    # the inertial branch
    "estimate_sequence": "inertial", "InertialEstimator": "inertial", "InertialResult": "inertial",
    "calibrate_from_pose": "inertial", "fill_gaps": "inertial",
    # the visual branch
    "Grid": "pvh", "PVHConfig": "pvh", "CameraArray": "pvh", "sequence_volumes": "volumetric",
    # frame by frame
    "LiveEstimator": "streaming", "LiveFrame": "streaming", "run_live": "streaming",
    # the estimated motion as files
    "capture_dataset": "capture", "capture_sequence": "capture",
    # simulated against real IMUs
    "compare_imu": "fidelity", "fit_error_model": "fidelity",
    # training
    "TrainingConfig": "train", "load_config": "train",
}
_SUBMODULES = ("capture", "contact", "evaluate", "fidelity", "fusion", "imu_root", "inertial", "metrics", "model", "pvh",
               "streaming", "temporal", "train", "volumetric")

__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS, _SUBMODULES)
__all__ = ["__version__", *__all__]
