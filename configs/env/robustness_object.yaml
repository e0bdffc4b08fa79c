# Offline robustness suite on libero_object: the stock task (level 0) and seven perturbation axes x five levels, one
# lerobot-eval task group per cell (libero_object@camera-3, ...), 10 trials per task and cell, the paper's step
# budget, episode k on init state k with the same seed in every cell (docs/robustness.md, "Robustness offline"). Runs on stock
# LIBERO with the offline assets; its numbers are not LIBERO-Plus numbers. One axis or level: --env.axis=camera
# --env.level=0,3. `cotinyvla report OUTPUT_DIR` gives success per axis and level.
#   lerobot-eval --config_path=configs/env/robustness_object.yaml --policy.path=CHECKPOINT --output_dir=OUTPUT_DIR \
#     --env.records_dir=OUTPUT_DIR/records
env:
  type: cotinyvla_libero_robust
  task: libero_object
  axis: all
  level: all
  episode_length: 280
  observation_height: 256
  observation_width: 256
  think_videos: none
eval:
  n_episodes: 10
  batch_size: 1
  use_async_envs: false  # records join the policy's chunks in lerobot-eval's process
seed: 7
