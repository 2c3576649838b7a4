"""The learned bones without sensors (estimator/bone_model.py) and its hook in the inertial branch.

Oracles: an analytic rule the training must recover (the free bones a fixed function of the
sensored ones, other than the built-in rules); the rules themselves (an untrained model, a
missing sensor); forward kinematics for the mirror image; a save/load round trip; and, for a
model without the component, the rows of the same model (nothing changes).
"""
from dataclasses import replace

import numpy as np
import pytest
import torch

from totalcap.sim.core import conventions as cv
from totalcap.sim.core.skeleton import forward_kinematics, local_from_global
from totalcap.sim.core.topology import TC_JOINTS, default_skeleton, tc_skeleton

from totalcap.estimator.bone_model import (FREE_BONES, SENSOR_BONES, BoneModel, BoneModelConfig, BoneTraining,
                                           bone_errors, features, fit, mirror_rotations, random_heading,
                                           rule_rotations)
from totalcap.estimator.inertial import global_rotations, solve_pose
from totalcap.estimator.metrics import ROWS, format_table, table_rows

J = {n: i for i, n in enumerate(TC_JOINTS)}


def _random_sensored(n: int, rng) -> np.ndarray:
    """``(n, 21, 4)`` with random global rotations of the 13 sensored bones (each some 40° from
    the rest pose, the pelvis at a random heading) and identity elsewhere."""
    q = np.tile([1.0, 0, 0, 0], (n, len(TC_JOINTS), 1))
    for b in SENSOR_BONES:
        q[:, J[b]] = cv.rotvec_to_quat(rng.normal(0, 0.4, (n, 3)))
    return random_heading(q, rng)


def _analytic(q: np.ndarray) -> np.ndarray:
    """The free bones as a fixed function other than the rules: the spine slerped at 0.5, 0.7, 0.9
    of pelvis -> sternum, the neck at 0.8 of sternum -> head, the shoulders the sternum turned 20°
    about the forward axis, the hands the forearms turned 30° about their axis (a turn about the lateral
    axis keeps its sign in the mirror image, one about the forward axis flips it: mirror-symmetric)."""
    q = np.array(q, float)
    n = len(q)
    for b, t in (("Spine", 0.5), ("Spine1", 0.7), ("Spine2", 0.9)):
        q[:, J[b]] = cv.quat_slerp(q[:, J["Hips"]], q[:, J["Spine3"]], np.full(n, t))
    q[:, J["Neck"]] = cv.quat_slerp(q[:, J["Spine3"]], q[:, J["Head"]], np.full(n, 0.8))
    for side, s in (("Right", -1.0), ("Left", 1.0)):
        q[:, J[f"{side}Shoulder"]] = cv.quat_mul(q[:, J["Spine3"]], cv.rotvec_to_quat([s * np.radians(20), 0, 0]))
        q[:, J[f"{side}Hand"]] = cv.quat_mul(q[:, J[f"{side}ForeArm"]], cv.rotvec_to_quat([0, np.radians(30), 0]))
    return q


@pytest.fixture
def one_thread():
    """One torch thread (the machine's cores are shared; more threads only wait on each other)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_training_recovers_an_analytic_rule(one_thread):
    """Measured (seed 0): rules 18.4° mean over the free bones, learned 1.3° after 15 epochs on
    2000 frames (mirrored: 4000); the worst bone, the neck, 3.7°."""
    rng = np.random.default_rng(0)
    train, val = _analytic(_random_sensored(2000, rng)), _analytic(_random_sensored(1000, rng))
    torch.manual_seed(0)
    model = BoneModel(BoneModelConfig(hidden=(64, 64)))
    res = fit(model, train, val, BoneTraining(epochs=15, batch=128, lr=3e-3, noise_deg=0.0), log=None)
    rules, learned = bone_errors(None, val), bone_errors(model, val)
    assert rules["mean"] > 15.0                       # the rules are not the analytic function
    assert learned["mean"] < 2.6, learned              # 2× the measured 1.3°
    assert all(learned[b] < 7.5 for b in FREE_BONES), learned
    assert len(res["history"]) == 15 and res["best"]["score"] == min(h["val_mm"] for h in res["history"])


def test_untrained_model_gives_the_rules():
    q = _random_sensored(50, np.random.default_rng(1))
    s = q[:, [J[b] for b in SENSOR_BONES]]
    rule = rule_rotations(s)
    out = BoneModel().refine(s, rule)
    assert np.degrees(cv.quat_angle(out, rule)).max() < 1e-3       # float32 net, zero output
    assert np.all(np.sum(out * rule, -1) > 0)                        # the rules' signs


def test_features_do_not_depend_on_the_heading():
    rng = np.random.default_rng(2)
    q = _random_sensored(100, rng)
    s = q[:, [J[b] for b in SENSOR_BONES]]
    turned = random_heading(s, rng)
    assert np.abs(features(s) - features(turned)).max() < 1e-5


def test_mirror_is_an_involution_and_mirrors_the_skeleton():
    """Oracle: forward kinematics of the mirrored rotations on the (mirror-symmetric) default
    skeleton = the positions reflected (y -> -y) with left and right swapped; the rules commute
    with the mirror."""
    rng = np.random.default_rng(3)
    q = _random_sensored(40, rng)
    q = np.concatenate([q, _analytic(q)])
    m = mirror_rotations(q)
    assert np.allclose(mirror_rotations(m), q)
    skel = tc_skeleton(1.75)
    zero = np.zeros((len(q), 3))
    pos, _ = forward_kinematics(skel, zero, local_from_global(skel, q))
    pos_m, _ = forward_kinematics(skel, zero, local_from_global(skel, m))
    swap = [TC_JOINTS.index(n.replace("Left", "@").replace("Right", "Left").replace("@", "Right")) for n in TC_JOINTS]
    assert np.abs(pos_m - pos[:, swap] * [1, -1, 1]).max() < 1e-9
    s, s_m = (x[:, [J[b] for b in SENSOR_BONES]] for x in (q, m))
    free = [J[b] for b in FREE_BONES]
    r = np.tile([1.0, 0, 0, 0], q.shape[:2] + (1,))
    r[:, free] = rule_rotations(s)
    r[:, [J[b] for b in SENSOR_BONES]] = s
    r_m = r.copy()
    r_m[:, free] = rule_rotations(s_m)
    r_m[:, [J[b] for b in SENSOR_BONES]] = s_m
    assert np.degrees(cv.quat_angle(mirror_rotations(r)[:, free], r_m[:, free])).max() < 1e-6


def _trained_small(seed=0) -> BoneModel:
    """A model with non-zero weights (its answers differ from the rules)."""
    torch.manual_seed(seed)
    m = BoneModel(BoneModelConfig(hidden=(32,)), meta={"name": "test", "sources": {"x": {"licence": "CC0"}}})
    torch.nn.init.normal_(m.out.weight, std=0.05)
    return m.eval()


def test_save_load_round_trip(tmp_path):
    from totalcap.estimator.model import TotalCaptureModel

    m = _trained_small()
    q = _random_sensored(30, np.random.default_rng(4))
    s = q[:, [J[b] for b in SENSOR_BONES]]
    want = m.refine(s, rule_rotations(s))
    m.save(tmp_path / "bones.pt")
    back = BoneModel.load(tmp_path / "bones.pt")
    assert back.cfg == m.cfg and back.meta == m.meta
    assert np.array_equal(back.refine(s, rule_rotations(s)), want)
    full = TotalCaptureModel(None, None, None, None, bones=m)
    full.save(tmp_path)
    loaded = TotalCaptureModel.load(tmp_path)
    assert np.array_equal(loaded.bones.refine(s, rule_rotations(s)), want)
    (tmp_path / "old").mkdir()
    TotalCaptureModel(None, None, None, None).save(tmp_path / "old")       # a model file without the component
    assert TotalCaptureModel.load(tmp_path / "old").bones is None


def test_hook_uses_the_model_only_with_every_sensor():
    m = _trained_small(1)
    skel = default_skeleton(1.75)
    q = _random_sensored(20, np.random.default_rng(5))
    known = {b: q[:, J[b]] for b in SENSOR_BONES}
    rules = global_rotations(known, skel)
    learned = global_rotations(known, skel, m)
    free = [skel.index(b) for b in FREE_BONES]
    assert np.degrees(cv.quat_angle(rules[:, free], learned[:, free])).max() > 0.5
    hand_end = skel.index("RightHand_End")            # an end site follows its (learned) parent
    assert np.array_equal(learned[:, hand_end], learned[:, skel.index("RightHand")])
    sensored = [skel.index(b) for b in SENSOR_BONES]
    assert np.array_equal(learned[:, sensored], rules[:, sensored])
    without = {b: v for b, v in known.items() if b != "LeftForeArm"}
    assert np.array_equal(global_rotations(without, skel, m), global_rotations(without, skel))
    pos_r, _ = solve_pose(q[:, [J[b] for b in SENSOR_BONES]], skel, np.zeros((20, 3)))
    pos_l, _ = solve_pose(q[:, [J[b] for b in SENSOR_BONES]], skel, np.zeros((20, 3)), bones=m)
    assert np.array_equal(pos_r[:, 0], pos_l[:, 0]) and np.abs(pos_r - pos_l).max() > 1e-4


def test_rows_with_and_without_the_component(tiny_dataset):
    """A model without the component gives the six rows, exactly as before; with it the
    ``imu_rules`` row is, to the bit, the ``imu`` row of the model without it."""
    from totalcap.sim.formats.totalcapture import load_sequence

    from totalcap.estimator.evaluate import summarize
    from totalcap.estimator.model import TotalCaptureModel, run_sequence

    seq = load_sequence(tiny_dataset, "S1", "walking2")
    old = TotalCaptureModel(None, None, None, None)
    out_old = run_sequence(old, seq)
    assert set(out_old.rows) == set(ROWS)
    new = replace(old, bones=_trained_small(2))
    out_new = run_sequence(new, seq)
    assert np.array_equal(out_new.rows["imu_rules"], out_old.rows["imu"], equal_nan=True)
    assert np.nanmax(np.abs(out_new.rows["imu"] - out_old.rows["imu"])) > 1e-4
    doc_old, doc_new = summarize([out_old]), summarize([out_new])
    assert "imu_rules" not in doc_old["mpjpe_mm"] and "imu_rules" in doc_new["mpjpe_mm"]
    assert doc_new["mpjpe_mm"]["imu_rules"]["mean"] == pytest.approx(doc_old["mpjpe_mm"]["imu"]["mean"], abs=1e-9)
    assert "rule bones" not in format_table(doc_old["mpjpe_mm"])
    assert "Solved IMU (rule bones)" in format_table(doc_new["mpjpe_mm"])
    assert table_rows(ROWS) == ROWS and table_rows(["imu_rules"]).index("imu_rules") == ROWS.index("imu") + 1


def _posed(q: np.ndarray, skel, bones, offsets: dict) -> np.ndarray:
    """``q (n, 21, 4)`` with every free bone at what ``global_rotations`` gives from the sensored
    bones (rules, or ``bones``) turned by its constant offset ``offsets[bone]`` (identity if absent)."""
    G = global_rotations({b: q[:, J[b]] for b in SENSOR_BONES}, skel, bones)
    out = np.array(q, float)
    for b in FREE_BONES:
        out[:, J[b]] = cv.quat_mul(G[:, skel.index(b)], offsets.get(b, np.array([1.0, 0, 0, 0])))
    return out


def _full(q: np.ndarray, skel) -> np.ndarray:
    """``(n, J, 4)`` in ``skel``'s order: the 21 joints from ``q``, every other joint its parent's."""
    G = np.empty((len(q), skel.num_joints, 4))
    for j, (name, p) in enumerate(zip(skel.names, skel.parents)):
        G[:, j] = q[:, J[name]] if name in J else G[:, p]
    return G


@pytest.mark.parametrize("learned", [False, True], ids=["rules", "learned"])
def test_posture_recovers_constant_offsets_of_the_free_bones(learned):
    """A body whose free bones sit at constant offsets (10-25°) from what the rules, or the bones
    model, give: the offsets measured on 60 calibration frames are those offsets, and with them the
    forward kinematics of the sensored bones alone reproduce every joint of every later frame."""
    from totalcap.estimator.inertial import bone_posture

    rng = np.random.default_rng(11)
    skel, m = default_skeleton(1.75), (_trained_small(3) if learned else None)
    offsets = {b: cv.rotvec_to_quat(rng.normal(0, 1, 3) * np.radians(rng.uniform(10, 25)) / np.sqrt(3))
               for b in FREE_BONES}
    q = _posed(_random_sensored(200, rng), skel, m, offsets)
    posture = bone_posture(q[:60], skel, m)
    for b in FREE_BONES:
        assert np.degrees(cv.quat_angle(posture[skel.index(b)], offsets[b])) < 1e-6, b
    for j, name in enumerate(skel.names):
        if name not in FREE_BONES:
            assert np.array_equal(posture[j], [1.0, 0, 0, 0]), name
    sensored = q[:, [J[b] for b in SENSOR_BONES]]
    root = rng.normal(0, 1, (200, 3))
    want, _ = forward_kinematics(skel, root, local_from_global(skel, _full(q, skel)))
    with_posture, _ = solve_pose(sensored, skel, root, bones=m, posture=posture)
    without, _ = solve_pose(sensored, skel, root, bones=m)
    tc = [skel.index(n) for n in TC_JOINTS]
    assert np.abs(with_posture[:, tc] - want[:, tc]).max() < 1e-9
    assert np.abs(without[:, tc] - want[:, tc]).max() > 0.05       # 5 cm and more without it


def test_posture_of_free_bones_that_follow_the_rules_is_the_identity():
    from totalcap.estimator.inertial import bone_posture

    skel = default_skeleton(1.75)
    q = _posed(_random_sensored(50, np.random.default_rng(12)), skel, None, {})
    posture = bone_posture(q, skel)
    assert np.degrees(cv.quat_angle(posture, np.array([1.0, 0, 0, 0]))).max() < 1e-6
    q[:, J["Spine1"]] = np.nan                                      # no finite frame: no posture
    assert bone_posture(q, skel) is None


def test_estimate_sequence_takes_the_posture_from_the_calibration_frames(tiny_dataset):
    from totalcap.sim.formats.totalcapture import load_sequence

    from totalcap.estimator.inertial import estimate_sequence

    seq = load_sequence(tiny_dataset, "S1", "walking2")
    auto, none = estimate_sequence(seq), estimate_sequence(seq, bone_posture="none")
    assert auto.info["bone_posture"] == "ground truth of the calibration frames" and auto.posture is not None
    assert none.info["bone_posture"].startswith("none") and none.posture is None
    assert np.abs(auto.joints - none.joints).max() > 1e-6
    no_gt = replace(seq, gt_ori=None)
    assert estimate_sequence(no_gt).posture is None
    with pytest.raises(ValueError, match="bone_posture='gt'"):
        estimate_sequence(no_gt, bone_posture="gt")
    with pytest.raises(ValueError, match="bone_posture must be"):
        estimate_sequence(seq, bone_posture="yes")


def test_posture_oracle_script_runs_on_a_dataset(tiny_dataset, capsys):
    """scripts/bone_posture_oracle.py: the four rows, the posture no worse than without it."""
    from tests.conftest import load_script

    import re

    assert load_script("bone_posture_oracle").main(["--data", str(tiny_dataset)]) == 0
    found = (re.match(r"^(.*?)\s+([\d.]+) mm root-relative", line) for line in capsys.readouterr().out.splitlines())
    rows = {m.group(1): float(m.group(2)) for m in found if m}
    assert set(rows) == {"rules", "rules + posture", "learned bones", "learned bones + posture"}
    assert rows["rules + posture"] <= rows["rules"] + 1e-6
