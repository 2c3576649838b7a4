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
                 "--matte-noise", "none", "--body", "capsules"]) == 0
    return out


def _ious(a_root, b_root, cams=(1, 5), frames=120):
    from totalcap.sim.formats import layout
    from totalcap.sim.formats.mattes import MatteReader

    out = []
    for k in cams:
        with MatteReader(a_root / SEQ[0] / SEQ[1] / layout.matte_name(*SEQ, k)) as a, \
                MatteReader(b_root / SEQ[0] / SEQ[1] / layout.matte_name(*SEQ, k)) as b:
            for _ in range(frames):
                x, y = a.read() > 127, b.read() > 127
                out.append((x & y).sum() / max((x | y).sum(), 1))
    return np.array(out)


def test_replay_on_the_mesh_body(download, replayed, tmp_path):
    """The default body: the skinned mesh fitted to the replayed bone lengths (its record in the
    manifest, the IMU sites on its skin), against the generator's mesh mattes of the same motion."""
    from totalcap.sim.studio.generate import GenerateConfig, generate
    from totalcap.sim.studio.replay import replay_garment

    src, dl, base = download
    gen = tmp_path / "generated_mesh"
    generate(GenerateConfig(out=str(gen), subjects=1, resolution=(64, 36), max_frames=120, seconds=4.0, seed=1,
                            sequences=(SEQ[1],), matte_noise="none", body="mesh", garments=False),
             progress=False, log=lambda s: None)
    bare, dressed = tmp_path / "bare", tmp_path / "dressed"
    assert main(["replay", "--data", str(dl), "--out", str(bare), "--resolution", "64x36",
                 "--matte-noise", "none", "--garments", "off"]) == 0
    assert main(["replay", "--data", str(dl), "--out", str(dressed), "--resolution", "64x36",
                 "--matte-noise", "none", "--seed", "3"]) == 0
    man = json.loads((bare / "manifest.json").read_text())
    assert man["replay"]["body"] == "mesh" and man["replay"]["garments"] is False
    rec = man["shards"]["S1/walking2"]["replay"]
    assert rec["mounts"].endswith("on the mesh's skin")
    body = rec["body"]
    assert 0.95 <= body["volume_l"] / body["mass_kg"] <= 1.05 and body["garment"] is None
    assert abs(body["height_m"] - rec["height_m"]) < 0.08
    worn = json.loads((dressed / "manifest.json").read_text())["shards"]["S1/walking2"]["replay"]["body"]["garment"]
    assert worn == replay_garment(3, "S1").to_json()
    # the replayed mesh against the generator's (another fit: the subject's mass and girths differ) and
    # against the capsule replay. Measured: mean 0.917, min 0.840 (64x36); vs the capsules 0.863; the
    # clothes change 0.076 of the union. Asserted within about twice the measured 1 - IoU
    mesh_vs_gen, mesh_vs_caps = _ious(bare, gen), _ious(bare, replayed)
    clothed_vs_bare = _ious(dressed, bare)
    print("IoU replay mesh vs generator mesh: mean %.3f min %.3f; vs capsule replay: mean %.3f; clothed vs bare: "
          "mean %.3f" % (mesh_vs_gen.mean(), mesh_vs_gen.min(), mesh_vs_caps.mean(), clothed_vs_bare.mean()))
    assert mesh_vs_gen.mean() > 0.84 and mesh_vs_gen.min() > 0.68
    assert mesh_vs_caps.mean() < mesh_vs_gen.mean()
    assert clothed_vs_bare.mean() < 0.96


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
    # the paper's six, and the rule-bones baseline row of a model with learned bones (the bundled one)
    from totalcap.estimator.metrics import OPTIONAL_ROWS, ROWS

    assert set(ROWS) <= set(rows) <= set(ROWS) | set(OPTIONAL_ROWS)
    assert all(v is not None and np.isfinite(v["mean"]) for v in rows.values())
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
