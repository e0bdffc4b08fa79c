# The quickstart's model: a tiny random Qwen3.5 (`cotinyvla tiny-backbone DIR`) trained on the CPU.
#   lerobot-train --config_path=configs/policy/tiny_cpu.yaml --policy.backbone=DIR --dataset.root=...
policy:
  type: cotinyvla
  device: cpu
  push_to_hub: false
  proprio_hidden_dim: 64
  action_head_hidden_dim: 64
  max_plan_tokens: 192
  max_think_tokens: 120
num_workers: 0
wandb:
  enable: false
