#!/usr/bin/env bash
# Make a community SO-101 dataset trainable: inspect, drop faulty episodes, canonical camera names, degrees,
# instructions for placeholder tasks; every step writes a new folder, the source is never changed.
#
#   recipes/curate_community_dataset.sh you/so101_pick data/so101_pick [calibration.json]
#
# The calibration file (the recording arm's, from ~/.cache/huggingface/lerobot/calibration/robots/...) is
# needed only when the dataset holds -100..100 joints (LeRobot before 0.6 recorded them so); `inspect` says.
# CAMERA_MAP=laptop=front,phone=side overrides inferred roles; MODEL=<id or folder> picks the captioning VLM.
set -euo pipefail
REPO_ID=${1:?dataset id, e.g. you/so101_pick}
ROOT=${2:?local dataset folder}
CAL=${3:-}
S=${BIN:-.venv/bin}/smolmem
OUT=${OUT:-${ROOT%/}_curated}
"$S" curate inspect --repo-id "$REPO_ID" --root "$ROOT"
"$S" curate repair --repo-id "$REPO_ID" --root "$ROOT" --out-root "$OUT.1"
"$S" curate cameras --repo-id "$REPO_ID" --root "$OUT.1" --out-root "$OUT.2" ${CAMERA_MAP:+--map "$CAMERA_MAP"}
if [ -n "$CAL" ]; then
  "$S" curate units --repo-id "$REPO_ID" --root "$OUT.2" --to degrees --calibration "$CAL" --out-root "$OUT.3"
else
  cp -al "$OUT.2" "$OUT.3"
fi
if ! "$S" curate caption --repo-id "$REPO_ID" --root "$OUT.3" --out-root "$OUT" ${MODEL:+--model "$MODEL"}; then
  echo "captioning skipped (the error above says why); the tasks are kept as they are" >&2
fi
[ -d "$OUT" ] || cp -al "$OUT.3" "$OUT"   # nothing was captioned
rm -rf "$OUT.1" "$OUT.2" "$OUT.3"
"$S" curate inspect --repo-id "$REPO_ID" --root "$OUT"
echo "train it: .venv/bin/smolmem train --repo-id $REPO_ID --root $OUT --output-dir outputs/train/$(basename "$OUT") --preset nano-cpu"
