"""The MTw's range in the simulated IMU (totalcap.sim.studio.imu): per-axis saturation, recorded in
the presets, and preset files (``generate --imu-noise PRESET.json``) read with checks."""
from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from totalcap.sim.core.errors import FormatError
from totalcap.sim.studio.imu import IMU_PRESETS, ImuSimulator, imu_preset_json, read_imu_preset, sensor_rig


def test_saturated_readings_are_clipped_per_axis():
    """The simulated MTw clips each axis at its full scale: a sensor spun at 50 rad/s reads the
    ±2000 °/s range on that axis and the exact rate on the others."""
    rig = sensor_rig(("Pelvis",))
    d = mujoco.MjData(rig.model)
    d.qpos[:3] = [0.0, 0.0, 1.0]
    d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    d.qvel[3:6] = [50.0, 1.0, 0.0]                  # rad/s about x (beyond the range), y
    d.qacc[:3] = [0.0, 300.0, 0.0]                  # m/s² along y (beyond the range)
    mujoco.mj_inverse(rig.model, d)
    f = ImuSimulator(rig, IMU_PRESETS["none"], np.random.default_rng(0)).step(d)
    assert f.gyro[0, 0] == pytest.approx(np.radians(2000.0)) and f.gyro[0, 1] == pytest.approx(1.0)
    assert f.acc[0, 1] == pytest.approx(160.0) and abs(f.acc[0, 2] - 9.81) < 0.01
    assert IMU_PRESETS["xsens"].acc_range_mps2 == 160.0 and IMU_PRESETS["harsh"].gyro_range_dps == 2000.0


def test_preset_file_round_trip_and_checks(tmp_path):
    p = tmp_path / "p.json"
    p.write_text(json.dumps(imu_preset_json(IMU_PRESETS["harsh"], fit={"note": "provenance"})))
    assert read_imu_preset(p) == IMU_PRESETS["harsh"]
    p.write_text(json.dumps({"format": "totalcap-imu-noise/1", "error_model": {"acc_noise_ug": 300}}))
    assert read_imu_preset(p).acc_noise_ug == 300.0 and read_imu_preset(p).gyro_noise_dps == 0.01
    for bad, field in (({"acc_noise_ug": -1}, "acc_noise_ug"), ({"acc_noise_ug": "x"}, "acc_noise_ug"),
                       ({"bogus": 1}, "bogus"), ({"time_offset_s": [0.1]}, "time_offset_s"),
                       ({"calib_pose": "sit"}, "calib_pose"), ({"packet_loss": 2.0}, "packet_loss")):
        p.write_text(json.dumps({"format": "totalcap-imu-noise/1", "error_model": bad}))
        with pytest.raises(FormatError, match=field):
            read_imu_preset(p)
    p.write_text("{not json")
    with pytest.raises(FormatError, match="invalid JSON"):
        read_imu_preset(p)
