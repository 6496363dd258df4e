#!/usr/bin/env bash
# The upper bound of a twin task: SmolMem told the layout instead of having to see it.
# Records with the sim's privileged observation.environment_state (where the object is, where it goes; docs/twins.md),
# trains SmolMem (nano, CPU preset, memory and world model off) with --policy.use_environment_state=true, evaluates
# on held-out seeds (smolmem eval gives the twin's state to a checkpoint that reads it).
#
#   recipes/state_upper_bound.sh so101 PickPlace
#   EPISODES=125 STEPS=3000 recipes/state_upper_bound.sh so101 PickPlace    # the run in notes/results-history.md
#
# Not a policy for a real arm (it has no such key): it tells how much of a task's failure is perception. PickPlace,
# 125 demonstrations, 3000 steps: 96/100 told (notes/results-history.md, "The jaw heading"). On a 2-core CPU a batch-32 step takes
# ~0.25 s, so 3000 steps take ~13 min after a ~5 min prefill; recording 125 episodes takes ~4 min.
set -euo pipefail
ROBOT=${1:?robot: so101 or so100}
TASK=${2:?task: PickPlace, CueRecall or Conveyor}
EPISODES=${EPISODES:-125}
STEPS=${STEPS:-3000}
EVAL_EPISODES=${EVAL_EPISODES:-30}
N_ACTION_STEPS=${N_ACTION_STEPS:-50}  # PickPlace: executing the whole chunk grasps more often than 25 (notes/results-history.md)
OUT=${OUT:-outputs/recipes/${ROBOT}_${TASK}_state}
BIN=${BIN:-.venv/bin}
NAME=local/${ROBOT}_$(echo "$TASK" | tr '[:upper:]' '[:lower:]')_state

[ -f "$OUT/dataset/meta/info.json" ] && RESUME=--resume || RESUME=
"$BIN/smolmem" sim record --robot "$ROBOT" --task "$TASK" --episodes "$EPISODES" --repo-id "$NAME" --root "$OUT/dataset" \
    --environment-state $RESUME
"$BIN/smolmem" train --repo-id "$NAME" --root "$OUT/dataset" --output-dir "$OUT/train" --preset nano-cpu \
    --world-model-steps 0 --steps "$STEPS" -- --batch_size=32 --policy.use_memory=false \
    --policy.use_environment_state=true --policy.spatial_keypoints=8 --policy.scheduler_warmup_steps=50 \
    --policy.scheduler_decay_steps="$STEPS"
"$BIN/smolmem" eval --policy "$OUT/train/policy/checkpoints/last/pretrained_model" --robot "$ROBOT" --task "$TASK" \
    --episodes "$EVAL_EPISODES" --n-action-steps "$N_ACTION_STEPS" --output "$OUT/eval"
