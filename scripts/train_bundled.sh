#!/usr/bin/env bash
# Reproduce the bundled model (humanoid_models/bundled/model.pt) and its test table.
#   bash scripts/train_bundled.sh [WORK_DIR]      (default /tmp/totalcap_bundled)
# Training data: S1-S3, every procedural sequence plus the real BVH files of ../shared/data/bvh
# (when present), 8 s per procedural motion; S6-S12 (S6 the named heavy_female shape, S7-S12
# random shapes), the non-test sequences, 6 s per procedural motion; 320x180 mattes, xsens IMU
# noise, default matte noise, the capsule mannequin's mattes (--body capsules: the bundled model
# predates the mesh bodies). The procedural freestyle motions were redrawn since (smooth support
# changes, docs/motion_intake.md), so freestyle1-3 differ from the data that trained the model.
# Test data: the test sequences (walking2, freestyle3, acting3) of S1-S3 (seen subjects, unseen
# motions) and of S4-S5 (unseen subjects and motions).
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/totalcap_bundled}
BVH=../shared/data/bvh
[ -d "$BVH" ] || BVH=""
T=.venv/bin/totalcap
COMMON="--seconds 8 --resolution 320x180 --seed 0 --imu-noise xsens --matte-noise default --body capsules"
$T generate --motions procedural $BVH --subjects 2 $COMMON --out "$W/tc_sim" --workers 2
$T generate --motions procedural $BVH --subjects 1 --first-subject 3 $COMMON --out "$W/tc_sim_s3" --workers 2
TRAIN_SEQS=rom1,rom2,rom3,walking1,walking3,walking4,walking5,freestyle1,freestyle2,acting1,acting2,acting4,acting5
MORE="--seconds 6 --resolution 320x180 --seed 0 --imu-noise xsens --matte-noise default --body capsules --sequences $TRAIN_SEQS"
$T generate --motions procedural $BVH --subjects 4 --first-subject 6 $MORE --out "$W/tc_sim_more" --workers 2
$T generate --motions procedural $BVH --subjects 3 --first-subject 10 $MORE --out "$W/tc_sim_more2" --workers 2
$T generate --motions procedural --subjects 2 --first-subject 4 --sequences walking2,freestyle3,acting3 \
    $COMMON --out "$W/tc_sim_unseen" --workers 2
$T train --data "$W/tc_sim" "$W/tc_sim_s3" "$W/tc_sim_more" "$W/tc_sim_more2" --out "$W/model" --config scripts/bundled_config.json
$T evaluate --data "$W/tc_sim" "$W/tc_sim_s3" "$W/tc_sim_unseen" --model "$W/model" --json "$W/test_table.json"
