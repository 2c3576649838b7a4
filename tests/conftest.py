"""Test set-up shared by every folder.

- ``import totalcap.sim`` first, so MuJoCo picks the headless EGL backend (MUJOCO_GL default).
- ``load_script(name)``: a script of ``scripts/`` imported as a module (the scripts' tests).
- The real data (``../shared/data``: ``bvh/``, ``imu/``) through one fixture, ``shared_data``,
  and one parameter, ``shared_bvh`` (every real BVH file): a test that needs them is skipped,
  with the missing path in the reason, when they are absent; a missing file inside a present
  folder fails the test.
"""
from pathlib import Path

import totalcap.sim  # noqa: F401

import pytest
import torch

# One thread per test process: the suite runs under pytest-xdist (-n 2) on 2 cores, where
# torch's own thread pool would only oversubscribe them.
torch.set_num_threads(1)

# tests/conftest.py -> the repository -> its parent, beside which ../shared lives
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name: str):
    """``scripts/<name>.py`` imported as a module named ``name``."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _absent(path: Path) -> str:
    return f"real data absent: {path} not found (../shared/data, beside the repository)"


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The real data folder (``bvh/``, ``imu/``); skips the test, saying so, when it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(_absent(SHARED_DATA))
    return SHARED_DATA


def pytest_generate_tests(metafunc):
    """``shared_bvh``: one case per real BVH file in ``../shared/data/bvh`` (id: the file stem),
    or one case skipped with the reason when the folder is absent or empty."""
    if "shared_bvh" not in metafunc.fixturenames:
        return
    folder = SHARED_DATA / "bvh"
    files = sorted(folder.glob("*.bvh")) if folder.is_dir() else []
    params = files or [pytest.param(None, id="absent", marks=pytest.mark.skip(reason=_absent(folder / "*.bvh")))]
    metafunc.parametrize("shared_bvh", params, ids=lambda p: p.stem if isinstance(p, Path) else None)
