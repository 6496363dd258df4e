#!/usr/bin/env bash
# SmolMem (nano backbone, CPU recipe) on one twin task: record -> train (world model, then policy) -> evaluate.
#
#   recipes/twin_nano_cpu.sh so101 CueRecall            # or PickPlace / Conveyor; so100 for the SO-100 twin
#   STEPS=3000 EPISODES=100 recipes/twin_nano_cpu.sh so100 PickPlace
#
# The training arguments are the `nano-cpu` preset (smolmem/training/presets.py), the same the demo uses.
# On a 2-core CPU a policy step takes ~0.7 s (batch 8, memory and world model on: 0.68-0.74 s over steps 50-100,
# measured 2026-12-16), so the default 1500 steps take ~18 min; EVAL_EPISODES episodes take ~1.5 s each with 2 workers.
set -euo pipefail
ROBOT=${1:?robot: so101 or so100}
TASK=${2:?task: PickPlace, CueRecall or Conveyor}
EPISODES=${EPISODES:-50}
STEPS=${STEPS:-1500}
EVAL_EPISODES=${EVAL_EPISODES:-50}
WM_STEPS=${WM_STEPS:-150}
OUT=${OUT:-outputs/recipes/${ROBOT}_${TASK}_nano}
BIN=${BIN:-.venv/bin}
NAME=local/${ROBOT}_$(echo "$TASK" | tr '[:upper:]' '[:lower:]')

[ -f "$OUT/dataset/meta/info.json" ] && RESUME=--resume || RESUME=
"$BIN/smolmem" sim record --robot "$ROBOT" --task "$TASK" --episodes "$EPISODES" --repo-id "$NAME" --root "$OUT/dataset" $RESUME
"$BIN/smolmem" train --repo-id "$NAME" --root "$OUT/dataset" --output-dir "$OUT/train" --preset nano-cpu \
    --world-model-steps "$WM_STEPS" --steps "$STEPS" -- --batch_size=8 --policy.scheduler_warmup_steps=50 \
    --policy.scheduler_decay_steps="$STEPS"
"$BIN/smolmem" eval --policy "$OUT/train/policy/checkpoints/last/pretrained_model" --robot "$ROBOT" --task "$TASK" \
    --episodes "$EVAL_EPISODES" --output "$OUT/eval"
