"""The stream cleaner leaves impacts alone and still repairs glitches (totalcap.sim.preprocess.streams).

Oracle: a physics playback of a procedural walk (floor contact: real heel strikes) seen by the
simulated MTw IMUs (``xsens`` noise, ±160 m/s² / ±2000 °/s saturation). Every acc / gyro
excursion there is a physical event, so the cleaner must repair none of them; glitches planted
into the same stream (a replaced sample, inconsistent with both neighbours and with the gyro)
must still be found exactly.
"""
from __future__ import annotations

import numpy as np
import pytest

from totalcap.sim.preprocess.streams import CleanParams, clean_imu

LEGS = ("L_LowLeg", "R_LowLeg", "L_Foot", "R_Foot")


@pytest.fixture(scope="module")
def heel_strikes(tmp_path_factory):
    """``(quat, acc, gyro, names)`` (``(T, 13, ·)``) of 4 s of a physics-mode procedural walk as the
    generator writes it (subject S1, seed 0: the landings of frames 156-158 read 50-70 m/s²)."""
    from totalcap.sim.formats.totalcapture import read_sensors
    from totalcap.sim.studio.generate import GenerateConfig, plan_shards, run_shard

    out = tmp_path_factory.mktemp("phys")
    cfg = GenerateConfig(out=str(out), subjects=1, resolution=(32, 18), seconds=10.0, max_frames=240, seed=0,
                         physics=True, sequences=("walking1",))
    shard = plan_shards(cfg)[0][0]
    rec = run_shard(cfg, shard)
    assert rec["playback"]["mode"] == "physics"
    imu = read_sensors(out / "S1" / "walking1" / "walking1_Xsens_AuxFields.sensors")
    return imu.quat, imu.acc, imu.gyro, tuple(imu.names)


def test_heel_strikes_are_not_repaired(heel_strikes):
    """Without the impact rule the walk's heel strikes read as isolated acc outliers (measured:
    3, on the right foot and shank); with it none is repaired and they are listed as impacts."""
    q, a, g, names = heel_strikes
    legs = [names.index(s) for s in LEGS]
    peak = np.linalg.norm(a[:, legs], axis=-1).max()
    assert peak > 40.0                              # there are impacts to keep (measured 50-70 m/s²)
    old = clean_imu(q, a, g, names=names, params=CleanParams(keep_impacts=False)).report
    new = clean_imu(q, a, g, names=names)
    print("without the rule:", old.outliers, "with it:", new.report.outliers, "impacts:", new.report.impacts)
    assert sum(len(v) for s, v in old.outliers.items() if s in LEGS) >= 1
    assert not new.report.outliers and new.report.repaired == 0 and not new.report
    assert set(new.report.impacts) <= set(LEGS) and new.report.impacts
    assert new.acc.tobytes() == a.tobytes() and new.gyro.tobytes() == g.tobytes()


def test_glitches_in_the_physics_stream_are_still_found(heel_strikes):
    """A knock (one replaced acc sample), a two-sample knock and a gyro spike planted at
    frames away from the landings are repaired exactly, the impacts still left alone."""
    q, a, g, names = heel_strikes
    a, g = a.copy(), g.copy()
    pel, lsh, rfo = names.index("Pelvis"), names.index("L_LowLeg"), names.index("R_Foot")
    a[60, pel] = [90.0, 3.0, -2.0]
    a[120:122, lsh] += [[0.0, 70.0, 0.0], [0.0, 65.0, 0.0]]
    g[180, rfo] = [30.0, -5.0, 0.0]
    impacts = clean_imu(q, heel_strikes[1], heel_strikes[2], names=names).report.impacts
    near = {s: [f for f, _ in v] for s, v in impacts.items()}
    assert all(abs(f - t) > 3 for s, t in (("Pelvis", 60), ("L_LowLeg", 120), ("R_Foot", 180)) for f in near.get(s, []))
    r = clean_imu(q, a, g, names=names)
    assert r.report.outliers == {"Pelvis": [(60, "acc")], "L_LowLeg": [(120, "acc"), (121, "acc")],
                                 "R_Foot": [(180, "gyro")]}
    assert r.report.impacts == impacts

