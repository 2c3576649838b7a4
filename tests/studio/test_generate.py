"""The dataset generator against oracles: the motion's own FK, the IMU calibration identity,
the camera projection of the joints, byte-for-byte determinism, resume and failure handling."""
from __future__ import annotations

import hashlib
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import totalcap.sim  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from totalcap.sim.core import conventions as cv
from totalcap.sim.formats.calibration import read_calibration
from totalcap.sim.formats import totalcapture as tc
from totalcap.sim.studio.generate import (
    GenerateConfig,
    generate,
    guess_kind,
    plan_shards,
    run_shard,
    subject_shape,
)
from totalcap.sim.studio.generate import _load_motion  # the generator's own motion preparation (deterministic)
from totalcap.sim.core.topology import SENSOR_BONE, TC_JOINTS, TC_SENSORS

RES = (96, 54)


@pytest.fixture(scope="module")
def clean_dataset(wave_bvh, tmp_path_factory):
    d = tmp_path_factory.mktemp("clean")
    bvh = wave_bvh(d / "motions" / "wave_gesture.bvh", 24, walk=0.3)
    cfg = GenerateConfig(motions=(str(bvh),), out=str(d / "out"), subjects=1, resolution=RES,
                         imu_noise="none", matte_noise="none", seed=7,
                         ground_contact=False)   # the T-pose glides 0.75 m/s: planted, its feet would not
    generate(cfg, progress=False)
    return cfg


def test_ground_truth_is_the_motion_forward_kinematics(clean_dataset):
    cfg = clean_dataset
    (shard,), _ = plan_shards(cfg)
    assert shard.seq == "acting1"   # 'gesture' -> acting
    motion, _ = _load_motion(cfg, shard, subject_shape(cfg, 1).skeleton())
    pos, quat = motion.fk()
    idx = [motion.skeleton.index(j) for j in TC_JOINTS]
    s = tc.load_sequence(cfg.out, "S1", "acting1")
    assert s.num_frames == motion.num_frames == 24
    # MuJoCo's xpos / xquat written through inches and the Vicon frame == the project's FK
    np.testing.assert_allclose(s.gt_pos, pos[:, idx], atol=1e-6)
    assert np.max(cv.quat_angle(s.gt_ori, quat[:, idx])) < 1e-6
    # the BVH ground truth is the same motion
    from totalcap.sim.formats.bvh import read_bvh

    b = read_bvh(s.bvh_path, unit_m=cv.INCH, up="y")
    np.testing.assert_allclose(b.fk()[0][:, [b.skeleton.index(j) for j in TC_JOINTS]], pos[:, idx], atol=1e-5)


def test_imu_calibration_gives_back_the_bone_rotations(clean_dataset):
    s = tc.load_sequence(clean_dataset.out, "S1", "acting1")
    assert s.imu.names == TC_SENSORS and s.imu.valid.all() and s.imu.gyro is not None
    bones = [TC_JOINTS.index(SENSOR_BONE[n]) for n in TC_SENSORS]
    # R_bone = R_ref @ R_imu @ R_ib.T in the internal frame (loader-converted calibration)
    q_bone = cv.quat_mul(cv.quat_mul(s.calib_ref[None], s.imu.quat), cv.quat_conj(s.calib_bone)[None])
    assert np.max(cv.quat_angle(q_bone, s.gt_ori[:, bones])) < 1e-5
    # accelerometer at rest in the T-pose hold: gravity, |a| = 9.81
    np.testing.assert_allclose(np.linalg.norm(s.imu.acc[2], axis=-1), cv.GRAVITY, atol=1e-8)   # measured 4.4e-9


def test_mattes_cover_the_projected_joints(clean_dataset):
    s = tc.load_sequence(clean_dataset.out, "S1", "acting1", load_mattes=True)
    assert s.mattes.shape == (24, 8, RES[1], RES[0]) and set(np.unique(s.mattes)) == {0, 255}
    man = s.manifest
    # with matte noise 'none' the written calibration is the true rig
    true = man["calibration"]["true_calibration_cal"]
    assert (Path(clean_dataset.out) / "calibration.cal").read_text() == true
    inside = [TC_JOINTS.index(j) for j in ("Hips", "Spine1", "Spine3")]
    hits = 0
    for c, cam in enumerate(s.cameras):
        uv, z = cam.project(s.gt_pos[:, inside])
        px = np.round(uv).astype(int)
        ok = (px[..., 0] >= 1) & (px[..., 0] < cam.width - 1) & (px[..., 1] >= 1) & (px[..., 1] < cam.height - 1)
        t, j = np.nonzero(ok)
        # the pixel or a neighbour: the mesh body's lumbar spine lies 2.5 cm inside the back skin
        # (Anny's), less than a pixel at this resolution (measured: 1 of 576 one pixel off)
        vals = np.max([s.mattes[t, c, px[t, j, 1] + dv, px[t, j, 0] + du] for du in (-1, 0, 1) for dv in (-1, 0, 1)], 0)
        assert np.all(vals == 255), f"{cam.name}: trunk joints projected onto background"
        hits += len(vals)
        # and the matte is mostly background far from the body
        assert s.mattes[:, c].mean() < 0.2 * 255
    assert hits > 24 * 3 * 4


def test_manifest_records_everything(file_hashes, clean_dataset):
    out = Path(clean_dataset.out)
    man = json.loads((out / "manifest.json").read_text())
    assert man["gt_ori_quat_order"] == "xyzw" and man["seed"] == 7 and man["config"]["imu_noise"] == "none"
    for rel, h in man["files"].items():
        assert hashlib.sha256((out / rel).read_bytes()).hexdigest() == h, rel
    assert set(man["files"]) == {k for k in file_hashes(out) if k != "manifest.json"}
    sub = man["subjects"]["S1"]
    assert sub["bone_lengths_m"]["LeftForeArm"] > 0.2 and set(sub["imu_mounts"]) == set(TC_SENSORS)
    rec = man["shards"]["S1/acting1"]
    assert rec["frames"] == 24 and "time_offset_s" in rec["imu"] and rec["imu_lost"] == []
    assert "true_calib_bone_wxyz" in rec["imu"] and rec["source_sha256"]
    for k in ("numpy", "mujoco", "opencv", "totalcap"):
        assert k in man["versions"]


def test_same_seed_same_bytes_resume_and_interrupt(wave_bvh, file_hashes, tmp_path):
    bvh = wave_bvh(tmp_path / "m" / "walk_slow.bvh", 12, walk=0.5)
    base = GenerateConfig(motions=(str(tmp_path / "m"),), subjects=2, resolution=RES, seed=3, max_frames=6)
    a, b = replace(base, out=str(tmp_path / "a")), replace(base, out=str(tmp_path / "b"))
    generate(a, progress=False)
    ha = file_hashes(Path(a.out))
    assert "S2/walking1/TC_S2_walking1_cam8_matte.mkv" in ha and len(ha) == 2 + 2 * 16
    # an interrupted shard leaves nothing: no final folder, no temporary one
    shards, _ = plan_shards(b)

    def boom(n):
        raise KeyboardInterrupt

    Path(b.out).mkdir()
    with pytest.raises(KeyboardInterrupt):
        run_shard(b, shards[0], progress=boom)
    assert list(Path(b.out).rglob("*")) == [Path(b.out) / "S1"]
    generate(b, progress=False)
    assert file_hashes(Path(b.out)) == ha          # same command + seed -> identical bytes, manifest included
    # resume: finished shards are not regenerated
    mtimes = {p: p.stat().st_mtime_ns for p in Path(a.out).rglob("*.mkv")}
    generate(a, progress=False)
    assert {p: p.stat().st_mtime_ns for p in Path(a.out).rglob("*.mkv")} == mtimes
    # another seed gives other noise
    c = replace(base, out=str(tmp_path / "c"), seed=4)
    run_shard(c, plan_shards(c)[0][0])
    hc = file_hashes(Path(c.out))
    assert hc["S1/walking1/walking1_Xsens_AuxFields.sensors"] != ha["S1/walking1/walking1_Xsens_AuxFields.sensors"]
    # a different configuration in the same folder is refused
    from totalcap.sim.core.errors import UserError

    with pytest.raises(UserError, match="another configuration"):
        generate(replace(a, imu_noise="harsh"), progress=False)


def test_resume_redoes_a_shard_whose_record_is_corrupt(wave_bvh, file_hashes, tmp_path):
    """A finished shard whose shard.json is truncated, not UTF-8 or not an object is redone on
    resume (a warning naming the file), giving the same bytes; the other shard is kept."""
    wave_bvh(tmp_path / "m" / "walk_slow.bvh", 12, walk=0.5)
    cfg = GenerateConfig(motions=(str(tmp_path / "m"),), out=str(tmp_path / "o"), subjects=2, resolution=RES,
                         seed=3, max_frames=4)
    generate(cfg, progress=False)
    ref = file_hashes(Path(cfg.out))
    rec = Path(cfg.out) / "S1" / "walking1" / "shard.json"
    kept = Path(cfg.out) / "S2" / "walking1" / "TC_S2_walking1_cam1_matte.mkv"
    for bad in (rec.read_bytes()[:40], b"\xff\xfe{", b"[1, 2]"):
        rec.write_bytes(bad)
        mtime = kept.stat().st_mtime_ns
        msgs = []
        generate(cfg, progress=False, log=msgs.append)
        assert [m for m in msgs if str(rec) in m and "redoing shard S1/walking1" in m], msgs
        assert file_hashes(Path(cfg.out)) == ref                 # redone: the same bytes, manifest included
        assert kept.stat().st_mtime_ns == mtime                  # the finished shard is not regenerated


def test_bad_bvh_is_reported_and_skipped(wave_bvh, tmp_path):
    m = tmp_path / "m"
    wave_bvh(m / "a_walk.bvh", 6)
    good = (m / "a_walk.bvh").read_text().splitlines()
    good[7] = good[7].replace("OFFSET", "OFFSET x")  # a bad number in a hierarchy line
    (m / "b_broken.bvh").write_text("\n".join(good) + "\n")
    cfg = GenerateConfig(motions=(str(m),), out=str(tmp_path / "o"), subjects=1, resolution=RES, max_frames=4,
                         matte_noise="none")
    shards, skipped = plan_shards(cfg)
    assert [s.seq for s in shards] == ["walking1"]
    assert len(skipped) == 1 and "b_broken.bvh:8" in skipped[0]["error"]
    msgs = []
    generate(cfg, progress=False, log=msgs.append)
    man = json.loads((tmp_path / "o" / "manifest.json").read_text())
    assert list(man["shards"]) == ["S1/walking1"] and man["skipped"][0]["source"].endswith("b_broken.bvh")
    assert any("b_broken.bvh:8" in s for s in msgs)


def test_sequence_names_and_subject_shapes():
    assert guess_kind("cmu_131_01_start_walk_stop") == "walking"
    assert guess_kind("bandai_punch_normal_001") == "acting"
    assert guess_kind("bandai_respond_normal_001") == "acting"
    assert guess_kind("dance_07") == "freestyle" and guess_kind("xyz") == "freestyle"
    assert guess_kind("ROM_arms") == "rom"
    cfg = GenerateConfig(subjects=9, seed=1)
    shapes = [subject_shape(cfg, i) for i in range(1, 10)]
    assert len({s.height for s in shapes}) == 9 and all(1.5 < s.height < 2.0 for s in shapes)
    assert subject_shape(cfg, 8) == subject_shape(cfg, 8)                       # pure in (seed, subject)
    assert subject_shape(cfg, 8) != subject_shape(replace(cfg, seed=2), 8)      # random ones follow the seed


def test_procedural_shards(wave_bvh, tmp_path):
    wave_bvh(tmp_path / "m" / "walk.bvh", 6)
    cfg = GenerateConfig(motions=("procedural", str(tmp_path / "m")), out=str(tmp_path / "o"), subjects=2,
                         resolution=(64, 36), seconds=2.0, max_frames=6, imu_noise="none", matte_noise="none")
    shards, _ = plan_shards(cfg)
    s1 = [s.seq for s in shards if s.subject == "S1"]
    assert s1[:12] == [f"{k}{i}" for k in ("rom", "walking", "freestyle", "acting") for i in (1, 2, 3)]
    assert s1[12:] == ["walking4"] and len(shards) == 26   # a BVH walk comes after the library's
    sh = next(s for s in shards if s.key == "S2/walking2")
    rec = run_shard(cfg, sh)
    assert rec["frames"] == 6 and rec["retarget"] is None  # generated on the subject skeleton: no retarget
    motion, _ = _load_motion(cfg, sh, subject_shape(cfg, 2).skeleton())
    s = tc.load_sequence(cfg.out, "S2", "walking2")
    pos, _ = motion.fk()
    np.testing.assert_allclose(s.gt_pos, pos[:, [motion.skeleton.index(j) for j in TC_JOINTS]], atol=1e-6)
    # subject 2's skeleton, not subject 1's
    np.testing.assert_allclose(s.gt_pos[0, 0, 2], subject_shape(cfg, 2).skeleton().offsets[0, 2], atol=1e-9)  # measured 1e-10


def test_real_bvh_files_are_planned(shared_data, tmp_path):
    data = shared_data / "bvh"
    shards, skipped = plan_shards(GenerateConfig(motions=(str(data),), subjects=2))
    assert skipped == []
    seqs = {s.source.split("/")[-1]: s.seq for s in shards if s.subject == "S1"}
    assert seqs == {"bandai_punch_normal_001.bvh": "acting1", "bandai_respond_normal_001.bvh": "acting2",
                    "bandai_walk_normal_001.bvh": "walking1", "cmu_131_01_start_walk_stop.bvh": "walking2"}
    # 994 frames at 120 Hz -> about 497 at 60 Hz
    assert abs(next(s.frames for s in shards if s.seq == "walking2") - 497) <= 1


def test_cli(wave_bvh, tmp_path):
    from totalcap.cli import main

    bvh = wave_bvh(tmp_path / "wave.bvh", 4)
    rc = main(["generate", "--motions", str(bvh), "--out", str(tmp_path / "o"), "--subjects", "1",
               "--resolution", "64x36", "--max-frames", "3", "--no-progress", "--imu-noise", "harsh"])
    assert rc == 0 and (tmp_path / "o" / "S1" / "acting1" / "TC_S1_acting1_cam1_matte.mkv").is_file()
    assert main(["generate", "--motions", str(tmp_path / "nope.bvh"), "--out", str(tmp_path / "p")]) == 2


@pytest.mark.slow
def test_workers_give_the_same_bytes(wave_bvh, file_hashes, tmp_path):
    wave_bvh(tmp_path / "m" / "walk.bvh", 8)
    wave_bvh(tmp_path / "m" / "punch.bvh", 8)
    base = GenerateConfig(motions=(str(tmp_path / "m"),), subjects=2, resolution=RES, seed=5)
    generate(replace(base, out=str(tmp_path / "one")), progress=False, workers=1)
    generate(replace(base, out=str(tmp_path / "two")), progress=True, workers=2)
    assert file_hashes(tmp_path / "one") == file_hashes(tmp_path / "two")
