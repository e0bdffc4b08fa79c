# LIBERO-10 evaluation as in the paper: 50 trials per task, 520-step budget (OpenVLA-OFT's caps).
# Rendered at 256x256, the resolution of the public LIBERO datasets and of `cotinyvla demos` (LeRobot's
# default is 360x360); set --env.observation_height/width to your training data's.
#   lerobot-eval --config_path=configs/env/libero_10.yaml --policy.path=CHECKPOINT
env:
  type: libero
  task: libero_10
  episode_length: 520
  observation_height: 256
  observation_width: 256
eval:
  n_episodes: 50
  batch_size: 1
seed: 7
