"""``totalcap fidelity``: a synthetic dataset against itself (identical figures) and a noisier copy
against the original (the fit recovers the added noise), the JSON exactly as documented, and the
fitted preset accepted by ``generate --imu-noise``."""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from totalcap.cli import main
from totalcap.cli.fidelity import JSON_KEYS

ACC_SIGMA = 0.1      # m/s² per sample added to the copy
GYRO_SIGMA = 0.01    # rad/s per sample


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """One 150-frame synthetic walk (``xsens`` noise) and a copy with white noise added to its IMU stream."""
    from totalcap.sim.formats.totalcapture import read_sensors, write_sensors
    from totalcap.sim.studio.generate import GenerateConfig, generate

    base = tmp_path_factory.mktemp("fid")
    src = base / "data"
    generate(GenerateConfig(out=str(src), subjects=1, resolution=(32, 18), max_frames=150, seconds=4.0, seed=2,
                            sequences=("walking2",)), progress=False, log=lambda s: None)
    noisy = base / "noisy"
    shutil.copytree(src, noisy)
    p = noisy / "S1" / "walking2" / "walking2_Xsens_AuxFields.sensors"
    imu = read_sensors(p)
    rng = np.random.default_rng(7)
    imu.acc = imu.acc + rng.normal(0.0, ACC_SIGMA, imu.acc.shape)
    imu.gyro = imu.gyro + rng.normal(0.0, GYRO_SIGMA, imu.gyro.shape)
    write_sensors(p, imu)
    return src, noisy, base


def test_against_itself_is_identical(dataset, capsys):
    src, _, base = dataset
    js, png = base / "self.json", base / "self.png"
    assert main(["fidelity", "--data", str(src), "--sim", str(src), "--json", str(js), "--png", str(png)]) == 0
    doc = json.loads(js.read_text())
    assert list(doc) == ["sequences"] and list(doc["sequences"]) == ["S1/walking2"]
    sensors = doc["sequences"]["S1/walking2"]["sensors"]
    assert len(sensors) == 13 and all(tuple(f) == JSON_KEYS for f in sensors.values())
    for f in sensors.values():
        assert f["ori_median_deg"] < 1e-6 and f["ori_p90_deg"] < 1e-6 and f["acc_rms_ms2"] < 1e-9
        assert min(f["acc_corr_xyz"] + f["gyro_corr_xyz"]) > 1 - 1e-9 and f["acc_p99_real"] == f["acc_p99_sim"]
    assert png.stat().st_size > 10_000 and "Pelvis" in capsys.readouterr().out


def test_fit_recovers_the_added_noise_and_generate_accepts_it(dataset):
    """Against the original, the copy's residual is the added noise: the fitted white-noise densities
    are that noise (measured 2.5 % low for acc, 5.3 % low for gyro; asserted within twice that), the time
    offset 0, and the preset generates a dataset."""
    src, noisy, base = dataset
    fit = base / "fit.json"
    assert main(["fidelity", "--data", str(noisy), "--sim", str(src), "--fit", str(fit),
                 "--png", str(base / "n.png")]) == 0
    em = json.loads(fit.read_text())["error_model"]
    want_acc = ACC_SIGMA / math.sqrt(30.0) / 9.81e-6            # µg/√Hz at 60 Hz (σ = n √(fps/2))
    want_gyro = math.degrees(GYRO_SIGMA) / math.sqrt(30.0)      # °/s/√Hz
    print("acc", em["acc_noise_ug"], want_acc, "gyro", em["gyro_noise_dps"], want_gyro)
    assert em["acc_noise_ug"] == pytest.approx(want_acc, rel=0.05)
    assert em["gyro_noise_dps"] == pytest.approx(want_gyro, rel=0.11)
    assert em["time_offset_s"] == pytest.approx([0.0, 0.0], abs=1e-6) and em["ori_tilt_deg"] < 1e-6
    out = base / "gen"
    assert main(["generate", "--motions", "procedural", "--subjects", "1", "--sequences", "walking1",
                 "--max-frames", "5", "--seconds", "2", "--resolution", "32x18", "--no-progress",
                 "--out", str(out), "--imu-noise", str(fit)]) == 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["shards"]["S1/walking1"]["imu"]["error_model"]["acc_noise_ug"] == pytest.approx(em["acc_noise_ug"])


def test_bad_preset_is_a_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "totalcap-imu-noise/1", "error_model": {"acc_noise_ug": -3}}))
    rc = main(["generate", "--motions", "procedural", "--out", str(tmp_path / "o"), "--imu-noise", str(bad)])
    err = capsys.readouterr().err
    assert rc == 2 and "acc_noise_ug" in err and len(err.strip().splitlines()) == 1
    assert main(["generate", "--motions", "procedural", "--out", str(tmp_path / "o"), "--imu-noise", "bogus"]) == 2
