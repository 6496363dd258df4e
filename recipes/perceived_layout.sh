#!/usr/bin/env bash
# A twin task on pixels alone, through the layout: SmolMem trained told the layout (recipes/state_upper_bound.sh),
# then evaluated reading a layout perception's prediction instead of the sim's (smolmem perception train: a small
# CNN trained on the twin's own renders, labelled by the simulator; docs/twins.md).
#
#   recipes/perceived_layout.sh so101 PickPlace
#   recipes/perceived_layout.sh so101 PickPlace   # 8000 layouts, 3000 steps: the run in notes/results-history.md
#
# It reuses the upper-bound run's folder (same OUT) when that has run, so both numbers come from one checkpoint:
# eval/ (told the sim's layout) and eval_perceived/ (told what the perception sees in the first frame).
set -euo pipefail
ROBOT=${1:?robot: so101 or so100}
TASK=${2:?task: PickPlace, CueRecall or Conveyor}
LAYOUTS=${LAYOUTS:-8000}
PERCEPTION_STEPS=${PERCEPTION_STEPS:-3000}
EVAL_EPISODES=${EVAL_EPISODES:-30}
export N_ACTION_STEPS=${N_ACTION_STEPS:-50}
export OUT=${OUT:-outputs/recipes/${ROBOT}_${TASK}_state}
BIN=${BIN:-.venv/bin}
CKPT=$OUT/train/policy/checkpoints/last/pretrained_model

[ -f "$CKPT/config.json" ] || EVAL_EPISODES=$EVAL_EPISODES "$(dirname "$0")/state_upper_bound.sh" "$ROBOT" "$TASK"
[ -f "$OUT/perception/model/model.safetensors" ] || "$BIN/smolmem" perception train --robot "$ROBOT" --task "$TASK" \
    --layouts "$LAYOUTS" --steps "$PERCEPTION_STEPS" --output "$OUT/perception"
"$BIN/smolmem" eval --policy "$CKPT" --robot "$ROBOT" --task "$TASK" --episodes "$EVAL_EPISODES" \
    --n-action-steps "$N_ACTION_STEPS" --perception "$OUT/perception/model" --output "$OUT/eval_perceived"
