#!/usr/bin/env bash
# Fine-tuning round of the bundled model (humanoid_models/bundled/model.pt): the CNN starts from the
# base round's CNN (scripts/train_bundled.sh) and sees 12 new subjects; the TSP LSTMs and the fusion
# are trained afresh on its 2-view estimates of the same data.
#   bash scripts/finetune_bundled.sh BASE_MODEL_DIR [WORK_DIR]      (default /tmp/totalcap_finetune)
# BASE_MODEL_DIR: the base round's model (WORK_DIR/model of scripts/train_bundled.sh; the shipped base
# is `git show 7220fa2:humanoid_models/bundled/model.pt > DIR/model.pt`, then BASE_MODEL_DIR=DIR).
# Data: S13-S24 (random shapes), procedural freestyle1-2, acting1-2, walking1, 6 s each; S13-S18 also
# play the four real BVH clips of ../shared/data/bvh (up to 600 frames each), all trained on as in the
# base round (a BVH-only dataset numbers its clips from 1, so the CMU walk is walking2 there: the
# config's sequences are the non-test ones plus walking2; tc_ft/tc_ft2 have no walking2).
# Four CNN steps, each starting from the previous step's CNN (cosine decay within each):
# scripts/finetune_config.json (every 2nd frame, 6 epochs at Adam 3e-4, estimator.cnn_views 2), then on
# the same data finetune_config_2.json (4 epochs at 1.5e-4) and finetune_config_3.json (4 epochs at
# 7.5e-5), then finetune_config_4.json (4 epochs at 1e-4) with five tall subjects added (S32-S33,
# S48-S50: the seed-0 random shapes of 1.88-1.94 m; freestyle1-2 and acting1-2, 6 s), as the
# training subjects had few bodies over 1.90 m and the tallest test subject (1.95 m) the visual
# branch's worst errors.
# Every step also trains the TSP LSTMs and the fusion on its CNN's estimates; only the last step's are
# kept (WORK_DIR/model_4 is the shipped model; the earlier steps' LSTMs do not feed the next step).
# Evaluate it as the last line of scripts/train_bundled.sh does, with --model WORK_DIR/model_4.
set -euo pipefail
cd "$(dirname "$0")/.."
BASE=${1:?usage: finetune_bundled.sh BASE_MODEL_DIR [WORK_DIR]}
W=${2:-/tmp/totalcap_finetune}
T=.venv/bin/totalcap
P="--resolution 320x180 --imu-noise xsens --matte-noise default --body capsules --seed 0 --workers 2"
SEQS=freestyle1,freestyle2,acting1,acting2,walking1
$T generate --motions procedural --subjects 6 --first-subject 13 --sequences $SEQS --seconds 6 $P --out "$W/tc_ft"
$T generate --motions procedural --subjects 6 --first-subject 19 --sequences $SEQS --seconds 6 $P --out "$W/tc_ft2"
DATA=("$W/tc_ft" "$W/tc_ft2")
if [ -d ../shared/data/bvh ]; then
    $T generate --motions ../shared/data/bvh --subjects 6 --first-subject 13 --max-frames 600 $P --out "$W/tc_ft_bvh"
    DATA+=("$W/tc_ft_bvh")
fi
$T train --data "${DATA[@]}" --out "$W/model" --config scripts/finetune_config.json --cnn-init "$BASE"
$T train --data "${DATA[@]}" --out "$W/model_2" --config scripts/finetune_config_2.json --cnn-init "$W/model"
$T train --data "${DATA[@]}" --out "$W/model_3" --config scripts/finetune_config_3.json --cnn-init "$W/model_2"
TALL=freestyle1,freestyle2,acting1,acting2
$T generate --motions procedural --subjects 2 --first-subject 32 --sequences $TALL --seconds 6 $P --out "$W/tc_ft3"
$T generate --motions procedural --subjects 3 --first-subject 48 --sequences $TALL --seconds 6 $P --out "$W/tc_ft4"
$T train --data "${DATA[@]}" "$W/tc_ft3" "$W/tc_ft4" --out "$W/model_4" --config scripts/finetune_config_4.json \
    --cnn-init "$W/model_3"
