"""The public API: every name of the packages' ``__all__`` resolves, submodule names stay
modules, and importing the packages loads none of the heavy libraries."""
import importlib
import subprocess
import sys

import pytest

PACKAGES = ["totalcap.sim.core", "totalcap.sim.preprocess", "totalcap.estimator"]


@pytest.mark.parametrize("name", PACKAGES)
def test_every_exported_name_resolves(name):
    pkg = importlib.import_module(name)
    assert pkg.__all__ and len(set(pkg.__all__)) == len(pkg.__all__)
    for n in pkg.__all__:
        assert getattr(pkg, n) is not None, n
    assert set(pkg.__all__) <= set(dir(pkg))


def test_submodules_stay_modules_whatever_the_import_order():
    code = ("import totalcap.estimator.evaluate as a\n"
            "from totalcap.estimator import evaluate as b, TotalCaptureModel\n"
            "import totalcap.estimator as E\n"
            "assert a is b is E.evaluate and callable(a.evaluate) and E.TotalCaptureModel is TotalCaptureModel\n")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_importing_the_packages_is_cheap():
    code = ("import sys\nimport " + ", ".join(PACKAGES) + "\n"
            "print(','.join(m for m in ('torch', 'cv2', 'scipy', 'mujoco') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.strip() == ""
