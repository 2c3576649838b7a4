"""totalcap.sim.preprocess — real recordings made usable: mattes by background subtraction,
IMU streams cleaned and aligned with the ground truth.

The names below are the public API. They are loaded on first use (OpenCV and SciPy are
imported only by the function that needs them), so ``import totalcap.sim.preprocess`` is cheap.
"""
from __future__ import annotations

from totalcap.sim.core.lazy import lazy_exports

_EXPORTS = {
    # totalcap.sim.preprocess.streams: IMU cleaning, lag, alignment
    "CleanParams": "streams", "CleanedImu": "streams", "StreamReport": "streams", "LagEstimate": "streams",
    "clean_imu": "streams", "clean_imu_data": "streams", "estimate_lag": "streams",
    "prepare_streams": "streams", "load_clean_sequence": "streams",
    # totalcap.sim.preprocess.bgsub: background subtraction
    "BgSubParams": "bgsub", "BackgroundModel": "bgsub", "matte_frame": "bgsub",
    "background_from_video": "bgsub", "background_from_videos": "bgsub", "background_from_image": "bgsub",
    "subtract_video": "bgsub",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS)
