#!/usr/bin/env bash
# Data (and then training) for the next bundled model, issues 24 and 25: mesh bodies in garments,
# a random studio per shard, IMU and matte noise at 0-4x the presets, the procedural library plus
# its extra motions, and the HDM05 corpus (CC BY-SA 3.0).
#   bash scripts/train_bundled_v2.sh [WORK_DIR] [STAGE...]     (default /tmp/totalcap_v2, all stages)
# Every stage resumes: a finished generate shard is kept, a rerun does only what is missing.
# Stages: split corpus train-procedural train-corpus train finetune lstms test evaluate ship evaluate-bundled
# (W/model, then W/model_b with a second CNN round, then W/model_c with the LSTMs and fusion on
# model_b's CNN: the shipped one, $FINAL; every evaluation is skipped when its
# JSON exists; the cross table's capsule-trained model is the bundled model before this retraining)
# Sizes fit a 2-core machine (about 6 h in all, 2 h 30 min of it the finetune stage): procedural S1-S3 (16 sequences) and S6-S8
# (15), 6 s each; the augmented corpus (378 clips) in two halves by sorted position, S20 and S21 (a
# clip and its augmented copy go to different bodies); the held-out clips likewise on S60 and S61.
# The corpus: the HDM05 subset of the GitHub repository zhangchi8620/JointLearning-HDM05 (its test/
# and train/ folders: ASF/AMC, 120 Hz, actors bd bk dg mm tr), unpacked under $HDM05 (default
# /work/corpus/hdm05). Actors bd, bk and dg train; mm and tr are held out for the held-out-motion
# table. The clips of ../shared/data/bvh (Bandai CC BY-NC, CMU) are never used for training; they are a
# second held-out test (other exporters), on S62-S63.
set -euo pipefail
cd "$(dirname "$0")/.."
W=${1:-/tmp/totalcap_v2}
shift || true
STAGES=${*:-split corpus train-procedural train-corpus train finetune lstms test evaluate ship evaluate-bundled}
HDM05=${HDM05:-/work/corpus/hdm05}
SHARED_BVH=${SHARED_BVH:-../shared/data/bvh}
T=.venv/bin/totalcap
PY=.venv/bin/python
FINAL="$W/model_c"     # the model the evaluate and ship stages take
TRAIN_SEQS=rom1,rom2,rom3,walking1,walking3,freestyle1,freestyle2,acting1,acting2
STUDIO="--rig random --noise-scale 0:4"
P="--resolution 320x180 --seed 0 --imu-noise xsens --matte-noise default --workers 2"

split() {   # symlink folders: $W/split/{train,heldout}/hdm05/<action folder>/<clips and skeletons>
    for part in train heldout; do
        if [ "$part" = train ]; then actors="bd bk dg"; else actors="mm tr"; fi
        for d in "$HDM05"/*/*/; do
            rel=${d#"$HDM05"/}
            for a in $actors; do
                for f in "$d"HDM_"$a"*; do
                    [ -e "$f" ] || continue
                    mkdir -p "$W/split/$part/hdm05/$rel"
                    ln -sf "$(readlink -f "$f")" "$W/split/$part/hdm05/$rel"
                done
            done
        done
    done
}

halves() {   # halves SRC DST: symlink folders DST/0 and DST/1, the clips of SRC by sorted position
    local i=0 f          # (file names are unique in the corpus; every ASF skeleton goes to both halves)
    mkdir -p "$2/0" "$2/1"
    while IFS= read -r f; do
        ln -sf "$(readlink -f "$f")" "$2/$((i % 2))/"
        i=$((i + 1))
    done < <(find -L "$1" -type f \( -name '*.bvh' -o -name '*.amc' \) | LC_ALL=C sort)
    find -L "$1" -type f -name '*.asf' | while IFS= read -r f; do
        ln -sf "$(readlink -f "$f")" "$2/0/"
        ln -sf "$(readlink -f "$f")" "$2/1/"
    done
}

for stage in $STAGES; do
    echo "== $stage ($(date -u +%H:%M:%S))"
    case $stage in
    split) split ;;
    corpus)   # retargeted, mirrored / time-warped / spliced copies, with sources.json (licences)
        $PY scripts/make_training_corpus.py --corpus "$W/split/train/hdm05" --licences scripts/corpus_licences.json \
            --out "$W/corpus_train" --variants 1 ;;
    train-procedural)
        $T generate --motions procedural procedural-extra --subjects 3 --sequences "$TRAIN_SEQS,crouch1,kneel1,kneel2,jump1,turn1,overhead1,floorsit1" \
            --seconds 6 $STUDIO $P --out "$W/proc_a"
        $T generate --motions procedural procedural-extra --subjects 3 --first-subject 6 \
            --sequences "$TRAIN_SEQS,crouch2,kneel1,jump2,turn2,overhead2,floorsit2" --seconds 6 $STUDIO $P --out "$W/proc_b" ;;
    train-corpus)
        halves "$W/corpus_train/clips" "$W/corpus_halves"
        for k in 0 1; do
            $T generate --motions "$W/corpus_halves/$k" --subjects 1 --first-subject $((20 + k)) --max-frames 600 \
                $STUDIO $P --out "$W/corpus_$k"
        done ;;
    test)   # the real-rig-like default studio: mesh bodies, and the procedural split on capsules too (the cross table)
        [ -d "$W/heldout_halves" ] || halves "$W/split/heldout/hdm05" "$W/heldout_halves"
        for body in mesh capsules; do
            $T generate --motions procedural --subjects 5 --sequences walking2,freestyle3,acting3 --seconds 8 \
                --body $body $P --out "$W/test_proc_$body"
        done
        for k in 0 1; do
            $T generate --motions "$W/heldout_halves/$k" --subjects 1 --first-subject $((60 + k)) --max-frames 600 \
                --body mesh $P --out "$W/test_mocap_mesh_$k"
        done
        if [ -d "$SHARED_BVH" ]; then   # other exporters' clips (CC BY-NC: tests only), two more unseen bodies
            $T generate --motions "$SHARED_BVH" --subjects 2 --first-subject 62 --max-frames 600 \
                --body mesh $P --out "$W/test_shared_mesh"
        fi ;;
    train)
        $T train --data "$W/proc_a" "$W/proc_b" "$W/corpus_0" "$W/corpus_1" --out "$W/model" \
            --config scripts/bundled_v2_config.json --cnn-init bundled
        $PY scripts/train_bone_model.py --corpus "$W/split/train/hdm05" --out "$W/bones" --attach "$W/model" ;;
    finetune)   # a second CNN round (16 epochs) from the trained model's CNN; the LSTMs and fusion afresh
        $T train --data "$W/proc_a" "$W/proc_b" "$W/corpus_0" "$W/corpus_1" --out "$W/model_b" \
            --config scripts/bundled_v2_finetune_config.json --cnn-init "$W/model"
        $PY scripts/train_bone_model.py --corpus "$W/split/train/hdm05" --out "$W/bones" --attach "$W/model_b" ;;
    lstms)      # the LSTMs, fusion and root velocity afresh on model_b's CNN, the IMU skeleton laid on all visual joints
        $T train --data "$W/proc_a" "$W/proc_b" "$W/corpus_0" "$W/corpus_1" --out "$W/model_c" \
            --config scripts/bundled_v2_lstm_config.json --cnn-from "$W/model_b"
        $PY scripts/train_bone_model.py --corpus "$W/split/train/hdm05" --out "$W/bones" --attach "$W/model_c" ;;
    evaluate)   # the new model and, for the cross table, the previous bundled one (capsule-trained)
        M1="$W/model_v1"
        [ -f "$M1/model.pt" ] || { mkdir -p "$M1"; git show 9952a2d:humanoid_models/bundled/model.pt > "$M1/model.pt"; }
        ev() { local out="$W/$1.json"; shift; [ -f "$out" ] || { $T evaluate --split all --json "$out.tmp" "$@" && mv "$out.tmp" "$out"; }; }
        ev eval_model_test_proc_mesh --data "$W/test_proc_mesh" --model "$FINAL"
        ev eval_model_test_proc_mesh_unseen --data "$W/test_proc_mesh" --subjects S4,S5 --model "$FINAL"
        ev eval_v1_test_proc_mesh_unseen --data "$W/test_proc_mesh" --subjects S4,S5 --model "$M1"
        for m in model v1; do
            M="$FINAL"; [ $m = model ] || M="$M1"
            ev eval_${m}_test_proc_capsules_unseen --data "$W/test_proc_capsules" --subjects S4,S5 --model "$M"
            ev eval_${m}_test_mocap_mesh --data "$W/test_mocap_mesh_0" "$W/test_mocap_mesh_1" --model "$M"
            [ ! -d "$W/test_shared_mesh" ] || ev eval_${m}_test_shared_mesh --data "$W/test_shared_mesh" --model "$M"
        done
        [ -f "$W/eval_model_out_of_view.json" ] || \
            $PY scripts/out_of_view.py --work "$W/out_of_view" --model "$FINAL" --json "$W/eval_model_out_of_view.json" ;;
    ship)   # the bundled model: the trained model with its IMU root on foot contact alone (the model card)
        $PY scripts/ship_bundled.py --model "$FINAL" --set imu_root=contact --sources "$W/corpus_train/sources.json" ;;
    evaluate-bundled)   # the shipped model (the model card's held-out, out-of-view and IMU-noise tables)
        evb() { local out="$W/$1.json"; shift; [ -f "$out" ] || { $T evaluate --split all --json "$out.tmp" "$@" && mv "$out.tmp" "$out"; }; }
        evb eval_bundled_test_mocap_mesh --data "$W/test_mocap_mesh_0" "$W/test_mocap_mesh_1" --model bundled
        [ ! -d "$W/test_shared_mesh" ] || evb eval_bundled_test_shared_mesh --data "$W/test_shared_mesh" --model bundled
        [ -f "$W/eval_bundled_out_of_view.json" ] || \
            $PY scripts/out_of_view.py --work "$W/out_of_view" --model bundled --json "$W/eval_bundled_out_of_view.json"
        $T generate --motions procedural --subjects 2 --first-subject 4 --sequences walking2,freestyle3,acting3 \
            --seconds 4 $P --out "$W/noise_base"
        $T study --data "$W/noise_base" --model bundled --what imu-noise --levels 0,1,4 --out "$W/study_imu_noise" ;;
    *) echo "unknown stage $stage" >&2; exit 2 ;;
    esac
done
