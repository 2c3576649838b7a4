"""``totalcap replay``: a download without video (ground truth + IMU stream + calibration.cal, the
fixture written here from a synthetic dataset) becomes a dataset with simulated mattes for every
camera, a simulated IMU stream, and the real files copied byte for byte; ``evaluate`` runs all six
rows on it, with the fusion on the real IMU stream, and says which modality is real."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from totalcap.cli import main

SEQ = ("S1", "walking2")


@pytest.fixture(scope="module")
def download(tmp_path_factory):
    """``(synthetic dataset, download)``: the download keeps the gt files, the .sensors and calibration.cal."""
    from totalcap.sim.studio.generate import GenerateConfig, generate

    base = tmp_path_factory.mktemp("replay")
    src = base / "synthetic"
    generate(GenerateConfig(out=str(src), subjects=1, resolution=(64, 36), max_frames=120, seconds=4.0, seed=1,
                            sequences=(SEQ[1],), matte_noise="none", body="capsules"),   # the replay's body
             progress=False, log=lambda s: None)
    dl = base / "download"
    (dl / SEQ[0] / SEQ[1]).mkdir(parents=True)
    shutil.copy(src / "calibration.cal", dl / "calibration.cal")
    for p in (src / SEQ[0] / SEQ[1]).iterdir():
        if p.name.startswith("gt_skel_gbl_") or p.suffix == ".sensors":
            shutil.copy(p, dl / SEQ[0] / SEQ[1] / p.name)
    return src, dl, base


@pytest.fixture(scope="module")
def replayed(download):
    src, dl, base = download
    out = base / "replayed"
    assert main(["replay", "--data", str(dl), "--out", str(out), "--resolution", "64x36",
                 "--matte-noise", "none"]) == 0
    return out


def test_replay_writes_the_layout(download, replayed):
    from totalcap.sim.formats import layout
    from totalcap.sim.formats.mattes import MatteReader
    from totalcap.sim.formats.totalcapture import discover, load_sequence

    src, dl, _ = download
    folder = replayed / SEQ[0] / SEQ[1]
    for p in (dl / SEQ[0] / SEQ[1]).iterdir():                      # the real files, byte for byte
        assert (folder / p.name).read_bytes() == p.read_bytes()
    assert (folder / layout.simulated_sensors_name(SEQ[1])).is_file()
    ref = discover(replayed)[0]
    assert list(ref.mattes) == [f"cam{k}" for k in range(1, 9)]
    assert ref.files["sensors_aux"].name == "walking2_Xsens_AuxFields.sensors"   # the real stream, not the simulated
    man = json.loads((replayed / "manifest.json").read_text())
    assert man["modalities"] == {"ground_truth": "real", "imu": "real", "mattes": "simulated",
                                 "imu_simulated": "simulated", "calibration": "real"}
    rec = man["shards"]["S1/walking2"]["replay"]
    assert rec["frames"] == 120 and rec["fk_error_mm"] < 1.0 and rec["mounts"].startswith("default")
    # the simulated mattes against the generator's (both noise-free): the same body, another mesh
    # (the replay's shape has the subject's bone lengths but default girths): IoU measured mean 0.966,
    # min 0.826; asserted within twice the measured 1 - IoU
    seq = load_sequence(replayed, *SEQ)
    assert seq.num_frames == 120
    ious = []
    for k in (1, 5):
        with MatteReader(folder / layout.matte_name(*SEQ, k)) as a, \
                MatteReader(src / SEQ[0] / SEQ[1] / layout.matte_name(*SEQ, k)) as b:
            for _ in range(120):
                x, y = a.read() > 127, b.read() > 127
                ious.append((x & y).sum() / max((x | y).sum(), 1))
    print("matte IoU replay vs generator: mean %.3f min %.3f" % (np.mean(ious), np.min(ious)))
    assert np.mean(ious) > 0.93 and np.min(ious) > 0.65
    assert man["gt_ori_convention"] == seq.manifest["gt_ori_convention"]


@pytest.mark.slow
def test_evaluate_runs_all_six_rows_on_the_replay(replayed, tmp_path, capsys):
    js = tmp_path / "e.json"
    assert main(["evaluate", "--data", str(replayed), "--quiet", "--json", str(js)]) == 0
    out = capsys.readouterr().out
    assert "real: calibration, ground_truth, imu; simulated: imu_simulated, mattes" in out
    doc = json.loads(js.read_text())
    rows = doc["mpjpe_rel_mm"]
    print({k: None if v is None else round(v["mean"], 1) for k, v in rows.items()})
    assert len(rows) == 6 and all(v is not None and np.isfinite(v["mean"]) for v in rows.values())
    assert doc["modalities"][str(replayed)]["imu"] == "real"


def test_replay_refuses_what_it_cannot_do(download, tmp_path, capsys):
    _, dl, _ = download
    assert main(["replay", "--data", str(dl), "--out", str(dl)]) == 2
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["replay", "--data", str(empty), "--out", str(tmp_path / "o")]) == 2
    assert "error" in capsys.readouterr().err


def test_fidelity_reads_the_replays_simulated_stream(replayed, tmp_path, capsys):
    """On a replay output, ``fidelity`` compares the copied real stream with the replay's simulated
    one: same motion, the real sensors' misalignment (5°) absorbed by the fitted mounting, so the
    orientations agree to the xsens fusion error (median per sensor measured 0.14-0.82°)."""
    js = tmp_path / "f.json"
    assert main(["fidelity", "--data", str(replayed), "--json", str(js), "--png", str(tmp_path / "f.png")]) == 0
    assert "the replay's simulated stream" in capsys.readouterr().out
    sensors = json.loads(js.read_text())["sequences"]["S1/walking2"]["sensors"]
    print({n: round(f["ori_median_deg"], 2) for n, f in sensors.items()})
    assert len(sensors) == 13 and max(f["ori_median_deg"] for f in sensors.values()) < 1.7
