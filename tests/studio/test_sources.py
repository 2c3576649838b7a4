"""The one motion loader (totalcap.sim.studio.sources.load_motion) against what it stands for: the
procedural library, the generators with their rng, and prepare_motion of the BVH reader."""
import numpy as np
import pytest

from totalcap.sim.core.topology import default_skeleton
from totalcap.sim.formats.bvh import read_bvh
from totalcap.sim.studio.motions import library
from totalcap.sim.studio.motions.walking import walking
from totalcap.sim.studio.retarget import prepare_motion
from totalcap.sim.studio.sources import load_motion


def _same(a, b):
    np.testing.assert_array_equal(a.root_pos, b.root_pos)
    np.testing.assert_array_equal(a.local_quat, b.local_quat)
    assert a.fps == b.fps and a.name == b.name and a.skeleton.names == b.skeleton.names


def test_procedural_sequence_is_the_library_s():
    sk = default_skeleton(1.75)
    m, rep = load_motion("procedural:walking2", sk, seed=3, seconds=3.0)
    assert rep is None                                           # same skeleton, 60 fps: not retargeted
    _same(m, library(3, 3.0, sk, names=["walking2"])["walking2"])


def test_procedural_generator_takes_the_seed_s_rng_and_parameters():
    sk = default_skeleton(1.75)
    m, _ = load_motion("procedural:walking", sk, seed=0, seconds=3.0, stops=False)
    _same(m, walking(sk, np.random.default_rng(0), seconds=3.0, stops=False))


def test_procedural_on_another_skeleton_or_rate_is_prepared():
    sk, other = default_skeleton(1.75), default_skeleton(1.60)
    m, rep = load_motion("procedural:rom1", sk, seed=1, seconds=2.0, draw_on=other)
    want, want_rep = prepare_motion(library(1, 2.0, other, names=["rom1"])["rom1"], sk)
    _same(m, want)
    assert rep is not None and rep.scale == want_rep.scale
    m30, rep30 = load_motion("procedural:rom1", sk, seed=1, seconds=2.0, fps=30.0)
    assert rep30 is not None and m30.fps == 30.0
    _same(m30, prepare_motion(library(1, 2.0, sk, names=["rom1"])["rom1"], sk, fps=30.0)[0])


def test_bvh_file_is_read_and_prepared(wave_bvh, tmp_path):
    sk = default_skeleton(1.75)
    p = wave_bvh(tmp_path / "wave.bvh", 30, walk=0.2)
    for src in (p, str(p), read_bvh(p)):
        m, rep = load_motion(src, sk, fps=30.0)
        want, want_rep = prepare_motion(read_bvh(p), sk, fps=30.0)
        _same(m, want)
        assert rep.scheme == want_rep.scheme


def test_unknown_sources_are_refused():
    sk = default_skeleton(1.75)
    with pytest.raises(ValueError, match="walking1"):
        load_motion("procedural:walking9", sk)
    with pytest.raises(ValueError, match="generator"):
        load_motion("procedural:walking1", sk, stops=False)   # parameters: only for a generator
    with pytest.raises(TypeError, match="motion source"):
        load_motion(42, sk)


def test_the_studio_package_exports_its_api_lazily():
    import totalcap.sim.studio as studio

    for name in studio.__all__:
        assert getattr(studio, name) is not None, name
    assert studio.load_motion is load_motion
    assert studio.generate_dataset.__name__ == "generate"
    with pytest.raises(AttributeError):
        studio.no_such_name  # noqa: B018
