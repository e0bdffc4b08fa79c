#!/usr/bin/env bash
# The run that met the closed-loop overfitting target of docs/training.md ("Before the preset: 8 + 8 frames"):
# the quickstart's four demos (libero_spatial tasks 0 and 1, init states 0 and 1) recorded at 64x64,
# the tiny backbone trained at batch 8 with cosine decay for 3000 steps, resumed to 6000 (80 epochs),
# then the quickstart's closed-loop evaluation of each checkpoint on the training init states.
# About 2 hours of training and 8 minutes per evaluated checkpoint on 2 CPU cores.
#
#   bash benchmarks/closed_loop_overfit.sh                 # writes outputs/closed_loop_overfit
#   OUT=/tmp/dry FIRST_STEPS=4 STEPS=8 EVAL_AT=8 EVAL_STEPS=16 bash benchmarks/closed_loop_overfit.sh  # dry run
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-outputs/closed_loop_overfit}"
FIRST_STEPS="${FIRST_STEPS:-3000}" STEPS="${STEPS:-6000}" EVAL_STEPS="${EVAL_STEPS:-300}"
EVAL_AT="${EVAL_AT:-1500 2250 3000 4500 6000}"  # the checkpoints to evaluate (training steps)
BIN=.venv/bin
[ -e "$OUT" ] && { echo "error: $OUT exists; remove it or set OUT to a new folder" >&2; exit 1; }
mkdir -p "$OUT"
export HF_HUB_OFFLINE=1

"$BIN"/cotinyvla tiny-backbone "$OUT/backbone"
"$BIN"/cotinyvla demos "$OUT/data" --suite libero_spatial --task-ids 0 1 --episodes-per-task 2 --max-steps 250 \
  --image-size 64
"$BIN"/cotinyvla annotate "$OUT/data"
"$BIN"/lerobot-train --policy.type=cotinyvla --policy.backbone="$OUT/backbone" --policy.device=cpu \
  --policy.push_to_hub=false --policy.proprio_hidden_dim=64 --policy.action_head_hidden_dim=64 \
  --policy.image_size=64 --policy.optimizer_lr_backbone=3e-4 --policy.optimizer_lr_heads=1e-3 \
  --policy.scheduler_decay=cosine --dataset.repo_id=local/cotinyvla_libero_demos --dataset.root="$OUT/data" \
  --batch_size=8 --steps="$FIRST_STEPS" --save_freq=$((FIRST_STEPS / 4)) --log_freq=50 --num_workers=1 \
  --trackio.enable=false --output_dir="$OUT/train"
# --resume keeps the optimizer and the data order; the schedule is rebuilt for the new --steps, so the
# rate restarts at half its peak and decays to zero again (the measured run; a single run of $STEPS is not).
"$BIN"/lerobot-train --config_path="$OUT/train/checkpoints/last/pretrained_model/train_config.json" --resume=true \
  --steps="$STEPS"
for step in $EVAL_AT; do
  name="$(printf %06d "$step")"  # LeRobot's checkpoint folder name
  "$BIN"/python - "$OUT/train/checkpoints/$name/pretrained_model" "$OUT/eval/$name" "$EVAL_STEPS" <<'EOF'
import sys
from pathlib import Path

from lerobot_cotinyvla.closed_loop_evaluation import evaluate_checkpoint, write_closed_loop_report

checkpoint, out, episode_length = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
result = evaluate_checkpoint(checkpoint, out, suite="libero_spatial", task_ids=[0, 1], episodes_per_task=2,
                             episode_length=episode_length, image_size=64, trained_init_states=2)
write_closed_loop_report(result, out)
print(checkpoint.parent.name, "training episodes solved:", result.success_rates()["training init states"])
EOF
done
