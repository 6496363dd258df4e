#!/usr/bin/env bash
# PickPlace on pixels from a recording alone: nothing the simulator knows, in training or at run time.
# Records expert demonstrations with only what lerobot-record writes on a real arm (cameras, joints, actions, task
# strings), labels each episode with where the gripper closed and opened (forward kinematics of its own joints:
# `smolmem perception label`), trains a layout perception on the recording's frames with those labels (the top
# camera calibrated: `--calibrated`; the arm's tool in the image corrects that calibration per episode), trains SmolMem
# told those labels, and joins both in one checkpoint that plain
# `lerobot-eval --policy.path=OUT/seeing --env.type=smolmem --env.task=SO101PickPlace-v0` runs on pixels.
#
#   recipes/pixels_from_recording.sh so101            # 200 episodes, 1600 steps: the run in docs/results.md
#   IMAGE_SIZE=256 STEPS=3200 recipes/pixels_from_recording.sh so101   # the longer recipe (~72 min)
#   PERCEPTION_STEPS=2000 recipes/pixels_from_recording.sh so101      # the perception twice as long: see below
#
# On a 2-core AMD EPYC (AVX2, fp32), nothing else running: recording ~10 min, labelling ~10 s, perception ~6 min,
# policy ~20 min (prefill ~5 min, then ~0.55 s a step; a second job on the cores makes it several times slower),
# evaluation ~2.5 min per 100 episodes with two workers. IMAGE_SIZE=256
# (the perception reads the cube with 4x the pixels; the policy still sees 128): recording ~16 min, perception
# ~18 min, policy ~30 min, 54 min in all (docs/results.md has what it reached).
# PERCEPTION_STEPS=2000 (~2 min more on a 2-core AMD EPYC Zen 5, ~2.3 estimated on a Zen 2): on the Zen 5 demo's
# recording and policy, 73-77/100 on the validation block against 66-69 at 1000 steps (three perception seeds), and
# 130/200 on the test block against 107/200 (146/200 against 124/200 from zero noise; docs/results.md). Not yet the
# default: the demo runs these settings and its 25 minutes have no room for it (issue 24).
# A real SO-101 recording takes the same steps from `smolmem perception label` on (its camera names and sizes as
# the perception's --cameras / --image-size; the top camera's pose must be the twin's for --calibrated).
set -euo pipefail
ROBOT=${1:-so101}
EPISODES=${EPISODES:-200}
STEPS=${STEPS:-1600}
PERCEPTION_STEPS=${PERCEPTION_STEPS:-1000}
# the checkpoint keeps an exponential moving average of the policy's weights (0 = the last step's weights): four
# training seeds gave 77-83/100 averaged against 61-85/100 plain on the validation block (docs/results.md)
WEIGHT_AVERAGE=${WEIGHT_AVERAGE:-0.995}
# each chunk's flow starts from the episode's noise times NOISE_SCALE (an inference setting the checkpoint keeps; 1:
# the noise it was trained from): 0 placed 124/200 and 152/200 on the test block where 1 placed 107/200 and 121/200
# (two Zen 5 demo checkpoints; docs/results.md). The recipe's fp32 rows there were measured with 1
NOISE_SCALE=${NOISE_SCALE:-0}
# the perception's wrist stem reads its camera averaged over WRIST_POOL x WRIST_POOL pixels (1: full resolution, as
# the rows measured up to 5e8ad34): a quarter cheaper a step, about as good on three seeds (docs/results.md)
WRIST_POOL=${WRIST_POOL:-4}
SAVE_FREQ=${SAVE_FREQ:-$STEPS}  # also keep a policy checkpoint every SAVE_FREQ steps (benchmarks/learning_curve.py)
IMAGE_SIZE=${IMAGE_SIZE:-128}  # the twin's cameras, square pixels (128 or 256); the policy resizes for its VLM
EVAL_EPISODES=${EVAL_EPISODES:-100}
SEED=${SEED:-100000}  # the validation block; report on the test block (SEED=200000) once settings are chosen
OUT=${OUT:-outputs/recipes/${ROBOT}_pixels_from_recording}
BIN=${BIN:-.venv/bin}
NAME=local/${ROBOT}_pick_place

RESUME=()  # a recording that was interrupted continues to EPISODES (a finished one: nothing to add)
[ -f "$OUT/dataset/meta/info.json" ] && RESUME=(--resume)
"$BIN/smolmem" sim record --robot "$ROBOT" --task PickPlace --episodes "$EPISODES" --image-size "$IMAGE_SIZE" \
    --repo-id "$NAME" --root "$OUT/dataset" "${RESUME[@]}"
[ -f "$OUT/labelled/meta/info.json" ] || "$BIN/smolmem" perception label --repo-id "$NAME" --root "$OUT/dataset" \
    --robot "$ROBOT" --out-root "$OUT/labelled"
[ -f "$OUT/perception/model/model.safetensors" ] || "$BIN/smolmem" perception train --robot "$ROBOT" \
    --dataset-root "$OUT/labelled" --calibrated --image-size "$IMAGE_SIZE" --steps "$PERCEPTION_STEPS" \
    --wrist-pool "$WRIST_POOL" --output "$OUT/perception"
"$BIN/smolmem" train --repo-id "${NAME}_kinematic" --root "$OUT/labelled" --output-dir "$OUT/train" \
    --preset nano-cpu --world-model-steps 0 --steps "$STEPS" --save-freq "$SAVE_FREQ" -- --batch_size=32 --policy.use_memory=false \
    --policy.use_environment_state=true --policy.spatial_keypoints=8 --policy.n_action_steps=50 \
    '--policy.environment_state_ignore=["object.z"]' --policy.prefix_cache_every=2 \
    --policy.scheduler_warmup_steps=$((STEPS / 30)) --policy.scheduler_decay_steps="$STEPS" \
    --policy.weight_average_decay="$WEIGHT_AVERAGE" --policy.inference_noise_scale="$NOISE_SCALE"
[ -d "$OUT/seeing" ] || "$BIN/smolmem" perception attach --policy "$OUT/train/policy/checkpoints/last/pretrained_model" \
    --perception "$OUT/perception/model" --output "$OUT/seeing"
"$BIN/smolmem" eval --policy "$OUT/seeing" --robot "$ROBOT" --task PickPlace --episodes "$EVAL_EPISODES" \
    --seed "$SEED" --output "$OUT/eval"
