# LIBERO-Plus libero_object: its 2518 perturbed tasks, one rollout each (the benchmark's protocol), with the
# paper's step budget and evaluation seed. Needs LIBERO-plus in place of hf-libero
# (benchmarks/libero_plus_env.sh). Whole suite in one process:
#   lerobot-eval --config_path=configs/env/libero_plus_object.yaml --policy.path=CHECKPOINT --output_dir=OUT
# or in shards (`cotinyvla libero-plus shards --suite libero_object --shards N --out SHARDS`), merged with
# `cotinyvla libero-plus merge`; `cotinyvla report` then gives success per axis and difficulty level.
env:
  type: libero_plus
  task: libero_object
  episode_length: 280
  observation_height: 256
  observation_width: 256
eval:
  n_episodes: 1
  batch_size: 1
seed: 7
