# LIBERO-object under the paper's protocol: 50 trials per task, its step budget (OpenVLA-OFT's caps), episode k
# of a task on its init state k with a seed derived from the evaluation seed, the suite and the task, at any
# --eval.batch_size (`--env.type=cotinyvla_libero`; docs/evaluation.md). Rendered at 256x256, the
# resolution of the public LIBERO datasets and of `cotinyvla demos` (LeRobot's default is 360x360);
# set --env.observation_height/width to your training data's. Add --env.records_dir=OUTPUT_DIR/records
# for per-episode records and THINK videos (`cotinyvla report OUTPUT_DIR` reads them).
#   lerobot-eval --config_path=configs/env/libero_object.yaml --policy.path=CHECKPOINT --output_dir=OUTPUT_DIR
env:
  type: cotinyvla_libero
  task: libero_object
  episode_length: 280
  observation_height: 256
  observation_width: 256
eval:
  n_episodes: 50
  batch_size: 1
  use_async_envs: false  # records join the policy's chunks in lerobot-eval's process
seed: 7
