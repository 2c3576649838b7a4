"""The Ray engine against the local engine (the oracle): the same bytes in both output modes,
a killed task retried, a bad BVH reported while the rest completes, resume after an
interrupted run. Ray runs locally on loopback only (``RAY_ADDRESS`` removed, 2 CPUs); the
tests that need it are slow (Ray's start alone is ~10 s here) and skipped without Ray.

    python -m pytest -q -m slow tests/studio/test_ray.py
"""
from __future__ import annotations

import functools
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

import pytest

import totalcap.sim  # noqa: F401  (MUJOCO_GL before mujoco)
from totalcap.sim.core.errors import UserError
from totalcap.sim.studio.engines import RayEngine, make_engine
from totalcap.sim.core.errors import UserError
from totalcap.sim.studio.generate import GenerateConfig, generate, plan_shards, run_shard

RES = (96, 54)

# parses as BVH (so it is planned) but no joint naming scheme fits it: run_shard raises UserError
BAD_BVH = """HIERARCHY
ROOT foo
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT bar
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 10 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0166667
0 90 0 0 0 0 0 0 0
0 90 0 0 0 0 0 0 0
0 90 0 0 0 0 0 0 0
"""


def test_without_ray_the_engine_says_how_to_install(wave_bvh, monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)     # `import ray` raises ImportError
    with pytest.raises(UserError, match=r"pip install 'totalcap\[ray\]'"):
        make_engine("ray")
    from totalcap.cli import main

    bvh = wave_bvh(tmp_path / "wave.bvh", 4)
    rc = main(["generate", "--motions", str(bvh), "--out", str(tmp_path / "o"), "--engine", "ray", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install 'totalcap[ray]'" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists()              # refused before anything is written
    with pytest.raises(UserError, match="need --engine ray"):
        make_engine("local", address="127.0.0.1:6379")
    with pytest.raises(UserError, match="unknown engine"):
        make_engine("spark")


# ---------------------------------------------------------------------------
# With Ray (local instance, loopback only)
# ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def ray_local():
    ray = pytest.importorskip("ray")
    saved = os.environ.pop("RAY_ADDRESS", None)        # never join a cluster named by the environment
    ray.init(address="local", num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1",
             log_to_driver=False)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])   # _attempt runs in the workers
    try:
        yield ray
    finally:
        ray.shutdown()
        if saved is not None:
            os.environ["RAY_ADDRESS"] = saved


@pytest.fixture(scope="module")
def reference(wave_bvh, file_hashes, tmp_path_factory):
    """Motions (2 BVHs) and the dataset the local engine writes from them (2 subjects)."""
    d = tmp_path_factory.mktemp("ref")
    wave_bvh(d / "m" / "walk_slow.bvh", 10, walk=0.4)
    wave_bvh(d / "m" / "punch_fast.bvh", 10)
    cfg = GenerateConfig(motions=(str(d / "m"),), out=str(d / "local"), subjects=2, resolution=RES, seed=11)
    generate(cfg, progress=False)
    return cfg, file_hashes(Path(cfg.out))


def _attempt(cfg, shard, progress=None, *, log_dir, kill=(), fail=()):
    """run_shard, logging each attempt; a shard in ``kill`` dies (``os._exit``) mid-shard on its
    first attempt, once its frames are rendered and its temporary folder is half written; a shard
    in ``fail`` raises a shard error of its own (a UserError) on every attempt."""
    log = Path(log_dir)
    with open(log / f"{shard.subject}_{shard.seq}.attempts", "a") as f:
        f.write(f"{os.getpid()}\n")
    if shard.key in fail:
        raise UserError(f"{shard.key}: a bad input of its own")
    if shard.key in kill and not (log / f"{shard.subject}_{shard.seq}.killed").exists():
        def die(n):
            (log / f"{shard.subject}_{shard.seq}.killed").write_text("1")
            os._exit(1)
        return run_shard(cfg, shard, progress=die)
    return run_shard(cfg, shard, progress=progress)


def _attempts(log_dir: Path) -> dict[str, int]:
    return {p.stem.replace("_", "/"): len(p.read_text().split()) for p in log_dir.glob("*.attempts")}


def _without_manifest(h: dict) -> dict:
    return {k: v for k, v in h.items() if k != "manifest.json"}


@pytest.mark.slow
@pytest.mark.parametrize("output", ["shared", "driver"])
def test_ray_writes_the_local_bytes(file_hashes, ray_local, reference, tmp_path, output):
    cfg, ref = reference
    out = replace(cfg, out=str(tmp_path / output))
    frames = []
    engine = RayEngine(output=output)
    generate(out, progress=False, engine=engine)
    got = file_hashes(Path(out.out))
    assert _without_manifest(got) == _without_manifest(ref)      # every file, byte for byte, no .tmp left
    man = json.loads((Path(out.out) / "manifest.json").read_text())
    ref_man = json.loads((Path(cfg.out) / "manifest.json").read_text())
    assert man["shards"] == ref_man["shards"] and man["files"] == ref_man["files"]
    assert ray_local.is_initialized()                              # an instance it did not start is left running
    if output == "shared":
        # progress: the frames of every shard, reported on the driver as tasks complete
        RayEngine(output=output).run(replace(cfg, out=str(tmp_path / f"p{output}")),
                                     plan_shards(cfg)[0], frames.append, lambda s, e=None: None,
                                     run_shard=run_shard)
        assert sorted(frames) == sorted(s.frames for s in plan_shards(cfg)[0]) and sum(frames) == 40


@pytest.mark.slow
def test_killed_task_is_retried_and_bad_bvh_is_reported(file_hashes, ray_local, reference, tmp_path):
    cfg, ref = reference
    m = tmp_path / "m"
    m.mkdir()
    for p in Path(cfg.motions[0]).iterdir():
        (m / p.name).write_bytes(p.read_bytes())
    (m / "zz_kick.bvh").write_text(BAD_BVH)            # cannot be retargeted: skipped when planning
    logs = tmp_path / "logs"
    logs.mkdir()
    out = replace(cfg, motions=(str(m),), out=str(tmp_path / "o"))
    run = functools.partial(_attempt, log_dir=str(logs), kill=("S1/walking1",), fail=("S2/acting1",))
    msgs = []
    generate(out, progress=False, log=msgs.append, engine=RayEngine(output="shared", run=run))
    assert (logs / "S1_walking1.killed").exists()       # the first attempt did die
    att = _attempts(logs)
    assert att.pop("S1/walking1") == 2                  # ... and Ray retried it
    assert att == {"S1/acting1": 1, "S2/acting1": 1, "S2/walking1": 1}   # a shard's own error is not retried
    # the good shards' data files are the local ones byte for byte, and the killed attempt's
    # .tmp folder is gone (shard.json differs: it names the copied BVH and another config)
    def data(h):
        return {k: v for k, v in h.items() if k != "manifest.json" and not k.endswith("shard.json")}

    assert data(file_hashes(Path(out.out))) == {k: v for k, v in data(ref).items() if not k.startswith("S2/acting1/")}
    man = json.loads((Path(out.out) / "manifest.json").read_text())
    assert sorted(man["shards"]) == ["S1/acting1", "S1/walking1", "S2/walking1"]
    failed = [s for s in man["skipped"] if "shard" in s]
    assert [s["shard"] for s in failed] == ["S2/acting1"] and "UserError: S2/acting1: a bad input" in failed[0]["error"]
    unplanned = [s for s in man["skipped"] if "shard" not in s]
    assert len(unplanned) == 1 and "zz_kick.bvh: cannot be retargeted" in unplanned[0]["error"]
    assert all("Traceback" not in s["error"] for s in man["skipped"])
    assert sum("S2/acting1 failed" in s for s in msgs) == 1


@pytest.mark.slow
def test_resume_after_an_interrupted_run(file_hashes, ray_local, reference, tmp_path):
    cfg, ref = reference
    out = replace(cfg, out=str(tmp_path / "o"))
    logs = tmp_path / "logs"
    logs.mkdir()
    run = functools.partial(_attempt, log_dir=str(logs))
    shards, _ = plan_shards(out)
    Path(out.out).mkdir()
    first = []

    def ctrl_c(shard, err=None):                         # the user presses Ctrl-C once a shard is done
        first.append(shard)
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        RayEngine(run=run).run(out, shards, None, ctrl_c)
    done = [s for s in shards if (Path(out.out) / s.subject / s.seq / "shard.json").is_file()]
    assert first[0] in done and 1 <= len(done) < len(shards)   # the rest was cancelled
    kept = {p: p.stat().st_mtime_ns for s in done for p in (Path(out.out) / s.subject / s.seq).iterdir()}
    before = _attempts(logs)
    generate(out, progress=False, engine=RayEngine(run=run))
    assert _without_manifest(file_hashes(Path(out.out))) == _without_manifest(ref)
    assert {p: p.stat().st_mtime_ns for p in kept} == kept    # finished shards were not redone
    after = _attempts(logs)
    assert all(after[s.key] == before[s.key] for s in done)
    assert all(after[s.key] >= 1 for s in shards)


@pytest.mark.slow
def test_cli_engine_ray(file_hashes, ray_local, reference, tmp_path):
    from totalcap.cli import main

    cfg, ref = reference
    w, h = RES
    rc = main(["generate", "--motions", cfg.motions[0], "--out", str(tmp_path / "o"), "--subjects", "2",
               "--resolution", f"{w}x{h}", "--seed", str(cfg.seed), "--engine", "ray", "--ray-output", "driver",
               "--no-progress"])
    assert rc == 0 and file_hashes(tmp_path / "o") == ref          # the manifest too: the engine is not in it
