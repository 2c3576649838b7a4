"""Test set-up: import ``sim`` first so MuJoCo picks the headless EGL backend (MUJOCO_GL default)."""
import totalcap.sim  # noqa: F401

import torch

# One thread per test process: the suite runs under pytest-xdist (-n 2) on 2 cores, where
# torch's own thread pool would only oversubscribe them.
torch.set_num_threads(1)
