"""totalcap.sim: the shared core, the file formats, the simulated studio and real-data preprocessing.

The layers, each importing only the ones before it:

* :mod:`totalcap.sim.core`: conventions (metres, seconds, radians, Z up, quaternions
  w x y z, column-vector rotations), the skeleton and its forward kinematics, the camera
  model, the TotalCapture topology, motions, errors and atomic file writes.
* :mod:`totalcap.sim.formats`: every reader and writer (BVH, TotalCapture, calibration.cal,
  mattes, Xsens exports) and the dataset layout's file names. Each format converts to the
  internal conventions here and only here.
* :mod:`totalcap.sim.studio`: the MuJoCo humanoid, retargeting, procedural motions,
  kinematic and physics playback, the IMU and camera models, the dataset generator.
* :mod:`totalcap.sim.preprocess`: real recordings (background subtraction, stream cleaning).

:mod:`totalcap.estimator` sits on the core, the formats and the preprocessing (never the
studio); :mod:`totalcap.cli` sits on top of all of them. ``tests/test_layers.py`` checks it.
"""
import os as _os

# Headless rendering by default; a user's own MUJOCO_GL wins.
_os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
