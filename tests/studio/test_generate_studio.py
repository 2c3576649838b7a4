"""generate with a studio per shard (``rig='random'``, ``noise_scale``): each shard's calibration in
its sequence folder, the drawn rig and noise factors in its record and the manifest, determinism,
and the config digest of an old-style dataset unchanged."""
from __future__ import annotations

import json
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest

import totalcap.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from totalcap.sim.core.errors import UserError
from totalcap.sim.formats import totalcapture as tc
from totalcap.sim.formats.calibration import read_calibration
from totalcap.sim.studio.generate import GenerateConfig, generate, plan_shards
from totalcap.sim.studio.imu import IMU_ERROR_FIELDS, IMU_PRESETS
from totalcap.sim.studio.render import MATTE_PRESETS

RES = (64, 36)


@pytest.fixture(scope="module")
def random_studio(tmp_path_factory):
    """Two subjects x one motion on random rigs with noise factors in [0, 4], generated twice."""
    from tests.studio.conftest import _wave_bvh

    d = tmp_path_factory.mktemp("studio")
    bvh = _wave_bvh(d / "m" / "walk_slow.bvh", 8, walk=0.3)
    cfg = GenerateConfig(motions=(str(bvh),), out=str(d / "a"), subjects=2, resolution=RES, seed=5,
                         rig="random", noise_scale=(0.0, 4.0))
    generate(cfg, progress=False)
    generate(replace(cfg, out=str(d / "b")), progress=False)
    return cfg


def _rel_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_each_shard_has_its_own_rig_and_noise_levels(random_studio):
    cfg = random_studio
    out = Path(cfg.out)
    assert not (out / "calibration.cal").exists()
    man = json.loads((out / "manifest.json").read_text())
    assert man["config"]["rig"] == "random" and man["config"]["noise_scale"] == [0.0, 4.0]
    assert man["calibration"]["file"] is None and man["calibration"]["true_calibration_cal"] is None
    counts, factors = [], []
    for key, rec in man["shards"].items():
        folder = out / key
        studio = rec["studio"]
        assert rec == json.loads((folder / "shard.json").read_text())       # the manifest holds the shard's record
        written = read_calibration(folder / "calibration.cal")
        true_path = folder / "true.cal"
        true_path.write_text(studio["true_calibration_cal"])
        true = read_calibration(true_path)
        true_path.unlink()
        mattes = sorted(folder.glob("TC_*_matte.mkv"))
        assert studio["rig"] == "random" and studio["cameras"] == len(written) == len(true) == len(mattes)
        assert f"{key}/calibration.cal" in man["files"] and f"{key}/calibration.cal" in rec["files"]
        # the written calibration is the true rig with the shard's calibration error (<= 4x the default's:
        # 0.05 deg and 3 mm per axis, 4 sigma, cameras within 10 m of the origin)
        f_imu, f_matte = studio["imu_noise_scale"], studio["matte_noise_scale"]
        assert 0.0 <= f_imu <= 4.0 and 0.0 <= f_matte <= 4.0
        err_c = max(np.linalg.norm(a.center - b.center) for a, b in zip(written, true))
        assert err_c <= 4 * f_matte * (0.003 * 3 ** 0.5 + np.radians(0.05) * 3 ** 0.5 * 10.0) + 1e-9
        # the IMU error model is the preset scaled by the shard's factor (a mocap clip calibrates on the truth)
        want = asdict(replace(IMU_PRESETS["xsens"].scaled(f_imu), calib_pose="vicon"))
        got = rec["imu"]["error_model"]
        assert got["calib_pose"] == "vicon"
        for k in IMU_ERROR_FIELDS:     # the record's numbers are rounded to 12 decimals
            np.testing.assert_allclose(got[k], want[k], rtol=1e-6, atol=1e-11)
        # the reader gives the sequence its own cameras
        cams = tc.load_sequence(out, *key.split("/")).cameras
        np.testing.assert_allclose([c.center for c in cams], [c.center for c in written], atol=1e-9)
        counts.append(len(written))
        factors.append((f_imu, f_matte))
    assert len(set(factors)) == 2 and factors[0][0] != factors[0][1]   # drawn per shard, IMU and matte apart


def test_same_seed_same_bytes_and_another_seed_other_rigs(random_studio, tmp_path):
    a, b = Path(random_studio.out), Path(random_studio.out).parent / "b"
    fa, fb = _rel_files(a), _rel_files(b)
    assert fa == fb
    shards, _ = plan_shards(random_studio)
    from totalcap.sim.studio.generate import _rig, shard_noise_scales

    other = replace(random_studio, seed=6)
    for s in shards:
        ra, ro = _rig(random_studio, s), _rig(other, s)
        assert len(ra) != len(ro) or not np.allclose([c.center for c in ra], [c.center for c in ro])
        assert shard_noise_scales(random_studio, s) != shard_noise_scales(other, s)


def test_noise_scale_with_the_default_rig(wave_bvh, tmp_path):
    bvh = wave_bvh(tmp_path / "m" / "walk_slow.bvh", 6, walk=0.3)
    cfg = GenerateConfig(motions=(str(bvh),), out=str(tmp_path / "o"), subjects=1, resolution=RES, seed=2,
                         noise_scale=(2.0, 2.0))
    generate(cfg, progress=False)
    rec = json.loads((tmp_path / "o" / "S1" / "walking1" / "shard.json").read_text())
    assert rec["studio"]["rig"] == "default" and rec["studio"]["cameras"] == 8
    assert rec["studio"]["imu_noise_scale"] == 2.0 == rec["studio"]["matte_noise_scale"]
    assert rec["imu"]["error_model"]["acc_noise_ug"] == pytest.approx(2 * IMU_PRESETS["xsens"].acc_noise_ug)
    assert len(read_calibration(tmp_path / "o" / "S1" / "walking1" / "calibration.cal")) == 8
    man = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert man["calibration"]["true_calibration_cal"] is not None      # the fixed rig's true cameras
    assert MATTE_PRESETS["default"].scaled(2.0).calib_rot_deg == pytest.approx(0.1)


def test_old_style_config_digests_are_unchanged():
    # digests of these configurations before noise_scale existed (the generator of commit 1a07891,
    # whose bodies were capsules)
    old = {"body": "capsules"} if "body" in GenerateConfig.__dataclass_fields__ else {}
    assert GenerateConfig(**old).digest() == "66600c51338ba3cc6e5decefabef8c1764dbc8f4d44693f575cfeac37af2ca0d"
    cfg = GenerateConfig(motions=("procedural",), sequences=("walking2", "acting3"), subjects=1,
                         resolution=(320, 180), seed=3, rig="x.cal", **old)
    assert cfg.digest() == "8fed5594e05253154fd04049ef1c82a7d2b4af70ff38ba9a3ac32e21e1b12321"
    assert "noise_scale" not in GenerateConfig().to_json()
    assert GenerateConfig(noise_scale=(0, 4)).to_json()["noise_scale"] == [0.0, 4.0]
    assert len({GenerateConfig().digest(), GenerateConfig(rig="random").digest(),
                GenerateConfig(noise_scale=(0, 4)).digest()}) == 3


def test_bad_noise_scale_is_refused(tmp_path, capsys):
    with pytest.raises(UserError, match="noise-scale"):
        plan_shards(GenerateConfig(noise_scale=(3.0, 1.0)))
    from totalcap.cli import main

    assert main(["generate", "--motions", "procedural", "--out", str(tmp_path / "o"), "--noise-scale", "4:1"]) == 2
    assert "LO:HI" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
