"""`totalcap study`: camera subsets, scaled noise models, and every study on the tiny dataset."""
import dataclasses
import json

import numpy as np
import pytest

from totalcap.estimator.evaluate import evaluate
from totalcap.estimator.model import EstimatorConfig, TotalCaptureModel
from totalcap.cli.study import (
    IMU_ERROR_FIELDS,
    MAX_PACKET_LOSS,
    camera_counts,
    camera_subsets,
    registered_presets,
    run_study,
    scale_imu_errors,
    scaled_preset,
)
from totalcap.estimator.train import TrainingConfig, train
from totalcap.sim.core.camera import look_at
from totalcap.sim.core.errors import UserError
from totalcap.sim.formats.totalcapture import iter_mattes, load_sequence
from totalcap.sim.studio.imu import IMU_PRESETS
from totalcap.sim.studio.render import MATTE_PRESETS
from totalcap.sim.studio.rig import default_rig

from totalcap.estimator.metrics import ROWS  # noqa: E402  (the table's six rows)


# ---------------------------------------------------------------------------
# Building blocks (no data)
# ---------------------------------------------------------------------------
def _ring(azimuths_deg, names):
    return [look_at(n, (5 * np.cos(np.radians(a)), 5 * np.sin(np.radians(a)), 2.2), (0, 0, 1), 160, 90, 150.0)
            for a, n in zip(azimuths_deg, names)]


def test_camera_subsets_of_the_totalcapture_rig():
    subsets = camera_subsets(default_rig())
    assert camera_counts(8) == [4, 6, 8]
    assert subsets == {4: ["cam1", "cam3", "cam5", "cam7"], 6: ["cam1", "cam2", "cam3", "cam5", "cam6", "cam7"],
                       8: [f"cam{k}" for k in range(1, 9)]}
    # numbered clockwise instead of counter-clockwise: the same paper subsets
    cw = _ring([-45.0 * k for k in range(8)], [f"cam{k + 1}" for k in range(8)])
    assert camera_subsets(cw) == subsets


@pytest.mark.parametrize("n", [5, 7, 10, 12])
def test_camera_subsets_are_evenly_spread_whatever_the_numbering(n):
    rng = np.random.default_rng(n)
    step = 360.0 / n
    az = np.arange(n) * step + 7.0
    cams = _ring(az[rng.permutation(n)], [f"c{k}" for k in range(n)])      # names in a random ring order
    azimuth = {c.name: np.degrees(np.arctan2(c.center[1], c.center[0])) % 360 for c in cams}
    for k, names in camera_subsets(cams).items():
        assert len(set(names)) == k
        a = np.sort([azimuth[m] for m in names])
        gaps = np.diff(np.append(a, a[0] + 360.0))
        # k of n equally spaced cameras: every gap is floor(n/k) or ceil(n/k) ring steps
        assert gaps.max() <= np.ceil(n / k) * step + 1e-6 and gaps.min() >= np.floor(n / k) * step - 1e-6, (k, gaps)
    assert camera_counts(n)[-1] == n


def test_camera_subsets_bad_counts():
    with pytest.raises(UserError, match="between 1 and"):
        camera_subsets(default_rig(), [0, 4])
    with pytest.raises(UserError, match="between 1 and"):
        camera_subsets(default_rig(), [9])


def test_scale_imu_errors_against_the_presets():
    xs, none = IMU_PRESETS["xsens"], IMU_PRESETS["none"]
    assert scale_imu_errors(xs, 1.0) == xs
    zero = scale_imu_errors(xs, 0.0)
    differ = {f.name for f in dataclasses.fields(zero) if getattr(zero, f.name) != getattr(none, f.name)}
    # every error 'none' switches off is off; kept: the calibration procedure and the fusion's gain
    # on a (now zero) magnetic disturbance
    assert differ == {"calib_pose", "mag_heading_gain"}
    two = scale_imu_errors(xs, 2.0)
    for f in dataclasses.fields(xs):
        a, b = getattr(xs, f.name), getattr(two, f.name)
        if f.name in IMU_ERROR_FIELDS:
            assert np.allclose(np.asarray(b, float), 2 * np.asarray(a, float)), f.name
        else:
            assert a == b, f.name
    assert scale_imu_errors(xs, 1e4).packet_loss == MAX_PACKET_LOSS
    with pytest.raises(ValueError):
        scale_imu_errors(xs, -1.0)


def test_scaled_preset_names_and_registration():
    assert scaled_preset("imu-noise", 1.0) == ("xsens", IMU_PRESETS["xsens"])
    assert scaled_preset("matte-noise", 0.0)[0] == "none"
    assert scaled_preset("matte-noise", 1.0)[0] == "default"
    name, model = scaled_preset("imu-noise", 0.5)
    assert name == "xsens*0.5" and model.acc_noise_ug == pytest.approx(0.5 * IMU_PRESETS["xsens"].acc_noise_ug)
    mname, mmodel = scaled_preset("matte-noise", 2.0)
    assert mname == "default*2" and mmodel == MATTE_PRESETS["default"].scaled(2.0)
    with registered_presets(imu={name: model}, matte={mname: mmodel}):
        assert IMU_PRESETS[name] is model and MATTE_PRESETS[mname] is mmodel
    assert name not in IMU_PRESETS and mname not in MATTE_PRESETS
    with pytest.raises(RuntimeError, match="other values"):
        with registered_presets(imu={"xsens": model}):
            pass
    assert IMU_PRESETS["xsens"] == scale_imu_errors(IMU_PRESETS["xsens"], 1.0)
    with pytest.raises(UserError, match=">= 0"):
        scaled_preset("matte-noise", -1.0)


def test_user_errors(tmp_path):
    with pytest.raises(UserError, match="unknown study 'volume'.*cameras, pvh-resolution"):
        run_study("volume", tmp_path, tmp_path, tmp_path / "out")
    with pytest.raises(UserError, match="no model"):
        run_study("cameras", tmp_path, tmp_path / "nomodel", tmp_path / "out")
    with pytest.raises(UserError, match="not a directory"):
        run_study("cameras", tmp_path / "nodata", tmp_path, tmp_path / "out")


# ---------------------------------------------------------------------------
# The studies on the tiny dataset (tests/estimator/conftest.py)
# ---------------------------------------------------------------------------
def _cfg():
    return TrainingConfig(seed=0, subjects=("S1",), sequences=("walking1",), cnn_epochs=1, cnn_batch=16, cnn_width=4,
                          cnn_hidden=32, tsp_hidden=16, tsp_layers=1, tsp_epochs=1, fusion_hidden=16, fusion_epochs=1,
                          device="cpu", estimator=EstimatorConfig(grid_n=16))


@pytest.fixture(scope="module")
def tiny_model(tiny_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("study_model")
    train([tiny_dataset], out, _cfg(), progress=False, log=lambda *_: None)
    return out


def _means(doc, metric="mpjpe_mm"):
    return {r: doc[metric][r]["mean"] for r in ROWS}


def test_cameras_study(tiny_dataset, tiny_model, tmp_path):
    import matplotlib.image

    out = tmp_path / "study"
    logs = []
    s = run_study("cameras", tiny_dataset, tiny_model, out, progress=False, log=logs.append)
    assert [l["x"] for l in s["levels"]] == [4, 6, 8]
    assert s["levels"][0]["cameras"] == ["cam1", "cam3", "cam5", "cam7"]
    for f in ("cameras.json", "cameras.md", "cameras.png", "cameras/cams4.json", "cameras/cams8.json"):
        assert (out / f).is_file(), f
    assert json.loads((out / "cameras.json").read_text()) == json.loads(json.dumps(s))
    img = matplotlib.image.imread(out / "cameras.png")
    assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
    md = (out / "cameras.md").read_text()
    assert "| Approach | 4 | 6 | 8 |" in md and "Fused-DL" in md
    # oracle: the 8-camera level is the plain evaluation with every camera; 4 cameras is evaluate(cameras=...)
    full = evaluate(tiny_dataset, TotalCaptureModel.load(tiny_model), align="start", log=None)
    four = evaluate(tiny_dataset, TotalCaptureModel.load(tiny_model), cameras="1,3,5,7", align="start", log=None)
    for metric in ("mpjpe_mm", "mpjpe_rel_mm", "mpjpe16_mm"):
        assert s["levels"][2][metric] == _means(full, metric)
        assert s["levels"][0][metric] == _means(four, metric)
    for r in ROWS:
        assert np.isfinite(s["levels"][0]["mpjpe_mm"][r])
    # resumable: a rerun reads every level back
    logs2 = []
    again = run_study("cameras", tiny_dataset, tiny_model, out, progress=False, log=logs2.append)
    assert sum("done before" in l for l in logs2) == 3 and again["levels"] == s["levels"]
    # a level made from something else is refused, not silently reused
    p = out / "cameras" / "cams6.json"
    doc = json.loads(p.read_text())
    doc["study"]["key"]["model_sha256"] = "0" * 64
    p.write_text(json.dumps(doc))
    with pytest.raises(UserError, match="another model"):
        run_study("cameras", tiny_dataset, tiny_model, out, progress=False, log=logs2.append)


def test_cameras_study_on_per_sequence_rigs(tiny_dataset, tiny_model, tmp_path):
    """`generate --rig random` gives each sequence its own rig (6-12 cameras): each level takes k
    cameras of each sequence's own rig, evenly spread, the counts those of the smallest rig."""
    import shutil

    from totalcap.sim.studio.generate import GenerateConfig, generate

    motions = tmp_path / "motions"
    motions.mkdir()
    for f in ("walk_1.bvh", "walk_2.bvh"):
        shutil.copy(tiny_dataset.parent / "motions" / f, motions / f)
    data = tmp_path / "data"
    generate(GenerateConfig(motions=(str(motions),), out=str(data), subjects=1, resolution=(160, 90), seed=4,
                            max_frames=40, rig="random", body="capsules", matte_noise="none"), progress=False)
    refs = {q: load_sequence(data, "S1", q).cameras for q in ("walking1", "walking2")}
    sizes = {q: len(c) for q, c in refs.items()}
    assert len(set(sizes.values())) == 2 or not all(
        np.allclose(a.center, b.center) for a, b in zip(*refs.values())), sizes   # two different rigs
    s = run_study("cameras", data, tiny_model, tmp_path / "study", split="all", progress=False, log=lambda *_: None)
    n = min(sizes.values())
    assert [l["x"] for l in s["levels"]] == camera_counts(n)
    for lv in s["levels"]:
        k = lv["x"]
        doc = json.loads((tmp_path / "study" / "cameras" / f"cams{k}.json").read_text())
        for q, cams in refs.items():
            used = doc["sequences"][f"S1/{q}"]["cameras"]
            assert used == camera_subsets(cams, [k])[k] and len(used) == k
    assert "of each sequence's own rig" in (tmp_path / "study" / "cameras.md").read_text()
    with pytest.raises(UserError, match="smallest rig"):
        run_study("cameras", data, tiny_model, tmp_path / "study2", split="all", levels=[n + 1], progress=False,
                  log=lambda *_: None)


@pytest.mark.slow
def test_retraining_studies(tiny_dataset, tiny_model, tmp_path):
    out = tmp_path / "study"
    logs = []
    s = run_study("pvh-resolution", tiny_dataset, tiny_model, out, levels=(8, 16), progress=False, log=logs.append)
    assert [l["id"] for l in s["levels"]] == ["n8", "n16"]
    assert any("= the study's model" in l for l in logs)              # 16³ is the model's own config
    m8 = TotalCaptureModel.load(out / "pvh_n8")
    assert m8.cnn.config["n"] == 8 and m8.config.grid_n == 8
    assert m8.meta["training"]["cnn_epochs"] == 1
    assert not (out / "pvh_n16").exists()
    assert s["levels"][1]["mpjpe_mm"] == _means(evaluate(tiny_dataset, TotalCaptureModel.load(tiny_model), align="start", log=None))
    assert s["levels"][0]["mpjpe_mm"] != s["levels"][1]["mpjpe_mm"]
    assert (out / "pvh-resolution.png").is_file() and "| Approach | 8³ | 16³ |" in (out / "pvh-resolution.md").read_text()
    logs2 = []
    run_study("pvh-resolution", tiny_dataset, tiny_model, out, levels=(8, 16), progress=False, log=logs2.append)
    assert not any("training into" in l for l in logs2) and sum("done before" in l for l in logs2) == 2

    v = run_study("train-volume", tiny_dataset, tiny_model, out, levels=(0.5,), epochs_scale=2.0, progress=False,
                  log=logs.append)
    m = TotalCaptureModel.load(out / "train_50")
    assert m.meta["training"]["train_fraction"] == 0.5
    assert m.meta["training"]["cnn_epochs"] == 2 and len(m.meta["history"]["cnn"]) == 2
    assert m.meta["sequences"] == ["S1/walking1"]          # round(0.5 x 1) -> at least one sequence
    assert v["levels"][0]["x"] == 50 and v["levels"][0]["label"] == "50%"
    assert all(np.isfinite(v["levels"][0]["mpjpe_mm"][r]) for r in ROWS)


def _manifest(root):
    return json.loads((root / "manifest.json").read_text())


def test_noise_levels_of_a_noise_scaled_dataset_are_the_preset_times_the_factor(tiny_dataset, tmp_path):
    """A dataset drawn with --noise-scale (a random factor per sequence): the noise study's level k is
    k x the preset on every sequence, the per-sequence draw dropped (said in the log)."""
    import shutil

    from totalcap.cli.study import generate_noise_dataset
    from totalcap.sim.studio.generate import GenerateConfig, generate

    motions = tmp_path / "motions"
    motions.mkdir()
    shutil.copy(tiny_dataset.parent / "motions" / "walk_2.bvh", motions / "walk_2.bvh")
    data = tmp_path / "data"
    generate(GenerateConfig(motions=(str(motions),), out=str(data), subjects=1, resolution=(64, 36), seed=2,
                            max_frames=30, body="capsules", noise_scale=(0.0, 4.0)), progress=False)
    assert _manifest(data)["shards"]["S1/walking1"]["studio"]["imu_noise_scale"] != 2.0
    logs = []
    out = generate_noise_dataset(data, "imu-noise", 2.0, tmp_path / "x2", split="all", progress=False,
                                 log=logs.append)
    man = _manifest(out)
    assert man["config"].get("noise_scale") is None and man["config"]["imu_noise"] == "xsens*2"
    assert any("every sequence alike" in l for l in logs)


@pytest.mark.slow
def test_noise_studies(tiny_dataset, tiny_model, tmp_path):
    out = tmp_path / "study"
    s = run_study("imu-noise", tiny_dataset, tiny_model, out, levels=(0, 1), progress=False, log=lambda *_: None)
    x0, x1 = s["levels"]
    doc1 = json.loads((out / x1["result"]).read_text())
    assert doc1["data_dir"] == str(tiny_dataset)                   # x1 = the dataset's own 'xsens' config
    gen = out / "data_imu-noise_0"
    man, orig = _manifest(gen), _manifest(tiny_dataset)
    assert man["config"]["imu_noise"] == "xsens*0" and "xsens*0" not in IMU_PRESETS
    assert set(man["shards"]) == {"S1/walking2"} and not (gen / "S1" / "walking1").exists()   # test split only
    em = man["shards"]["S1/walking2"]["imu"]["error_model"]
    assert em["acc_noise_ug"] == 0 and em["mount_misalign_deg"] == 0 and em["packet_loss"] == 0
    # only the IMU changed: the same motion, ground truth, mattes and calibration, other IMU streams
    for f, h in man["files"].items():
        if f.endswith((".mkv", "gt_skel_gbl_pos.txt", "calibration.cal")):
            assert orig["files"][f] == h, f
    assert man["files"]["S1/walking2/walking2_Xsens_AuxFields.sensors"] != \
        orig["files"]["S1/walking2/walking2_Xsens_AuxFields.sensors"]
    for r in ("pvh", "pvh_tsp"):
        assert x0["mpjpe_mm"][r] == x1["mpjpe_mm"][r]
    assert x0["mpjpe_rel_mm"]["imu"] != x1["mpjpe_rel_mm"]["imu"]

    # mattes: two generated levels, capped at 40 frames (the cap applies to every level alike)
    m = run_study("matte-noise", tiny_dataset, tiny_model, out, levels=(0, 2), max_frames=40, progress=False,
                  log=lambda *_: None)
    g0, g2 = out / "data_matte-noise_0", out / "data_matte-noise_2"
    assert _manifest(g0)["config"]["matte_noise"] == "none"
    man = _manifest(g2)
    assert man["config"]["matte_noise"] == "default*2" and man["config"]["max_frames"] == 40
    assert man["shards"]["S1/walking2"]["frames"] == 40 and [l["frames"] for l in m["levels"]] == [40, 40]
    # only the mattes (and the written calibration's error) changed: the same IMU streams and ground truth
    a, b = load_sequence(g0, "S1", "walking2"), load_sequence(g2, "S1", "walking2")
    assert a.num_frames == b.num_frames == 40
    for k in ("quat", "acc", "gyro", "mag"):
        assert np.array_equal(getattr(a.imu, k), getattr(b.imu, k)), k
    assert np.array_equal(a.gt_pos, b.gt_pos)
    assert (g0 / "calibration.cal").read_text() != (g2 / "calibration.cal").read_text()
    ma, mb = next(iter_mattes(a)), next(iter_mattes(b))
    assert set(np.unique(ma)) <= {0, 255} and len(np.unique(mb)) > 2        # clean vs soft, noisy mattes
    l0, l2 = m["levels"]
    assert l0["mpjpe_rel_mm"]["imu"] == pytest.approx(l2["mpjpe_rel_mm"]["imu"], rel=1e-12)   # root-relative FK: IMU only (float summation order)
    assert l0["mpjpe_mm"]["pvh"] != l2["mpjpe_mm"]["pvh"]
    assert all(np.isfinite(l[k][r]) for l in m["levels"] for k in ("mpjpe_mm", "mpjpe_rel_mm") for r in ROWS)
    assert (out / "matte-noise.png").is_file() and (out / "imu-noise.md").is_file()


def test_noise_study_needs_a_manifest(tiny_dataset, tiny_model, tmp_path):
    import shutil

    data = tmp_path / "copy"
    shutil.copytree(tiny_dataset, data, ignore=shutil.ignore_patterns("manifest.json", ".pvh_cache"))
    with pytest.raises(UserError, match="no manifest.json"):
        run_study("matte-noise", data, tiny_model, tmp_path / "out", progress=False, log=lambda *_: None)
