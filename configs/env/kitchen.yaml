# Franka Kitchen (Gymnasium-Robotics FrankaKitchen-v1) sub-tasks with CoTinyVLA's two views and an instruction each
# (`--env.type=cotinyvla_kitchen`; docs/kitchen.md): task 0 opens the microwave door, task 1 turns
# on the light switch (the two the scripted expert records), 2-6 the env's other sub-tasks. 9-dim joint-position
# state and joint-velocity actions at 12.5 Hz; `episode_length` is the env's own budget. Rendered at 128x128, the size
# `cotinyvla demos --suite franka_kitchen` records by default here; set --env.observation_height/width to your data's.
#   lerobot-eval --config_path=configs/env/kitchen.yaml --policy.path=CHECKPOINT --output_dir=OUTPUT_DIR
env:
  type: cotinyvla_kitchen
  task: franka_kitchen
  task_ids: [0, 1]
  episode_length: 280
  observation_height: 128
  observation_width: 128
eval:
  n_episodes: 10
  batch_size: 1
seed: 7
