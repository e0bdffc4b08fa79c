"""A tiny CoTinyVLA memorises a handful of samples through the real `lerobot-train`.

The smallest proof that the training path learns: a dataset of four frames written to LeRobotDataset
v3 files with its PLAN/THINK columns, which LeRobot's collate hands the policy with each batch, and
LeRobot's own training loop. Both losses must fall far below where they start; a head cut off from
the optimiser, labels that never reach the loss or a gradient that stops short all leave one of them
high.
"""

from __future__ import annotations

from tests.support.cli_runs import logged, run_lerobot_train
from tests.support.tiny_datasets import build_dataset

STEPS = 150
# Measured (logged every 10 steps): action L1 0.67 -> 0.011 and reasoning CE 6.2 -> 0.22 at step 150.
ACTION_L1_BELOW = 0.05
REASONING_CE_BELOW = 0.5


def test_tiny_policy_memorises_four_samples(tmp_path, tiny_backbone):
    root = build_dataset(tmp_path / "four_frames", episodes=1, frames=4)
    output = run_lerobot_train(
        [
            "--policy.type=cotinyvla",
            f"--policy.backbone={tiny_backbone}",
            "--policy.device=cpu",
            "--policy.push_to_hub=false",
            "--policy.image_size=64",
            "--policy.proprio_hidden_dim=32",
            "--policy.action_head_hidden_dim=32",
            "--policy.optimizer_lr_backbone=1e-3",
            "--policy.optimizer_lr_heads=1e-3",
            "--policy.paraphrase_prob=0",
            "--dataset.repo_id=local/cotinyvla_test",
            f"--dataset.root={root}",
            "--batch_size=4",
            "--num_workers=0",
            "--trackio.enable=false",
            f"--steps={STEPS}",
            f"--save_freq={STEPS}",
            "--log_freq=10",
            f"--output_dir={tmp_path / 'run'}",
        ],
        cwd=tmp_path,
    )
    action_l1, reasoning_ce = logged(output, "action_l1", STEPS // 10), logged(output, "reasoning_ce", STEPS // 10)
    assert all(tokens > 0 for tokens in logged(output, "reasoning_tokens", STEPS // 10))
    assert action_l1[-1] < ACTION_L1_BELOW < action_l1[0], action_l1
    assert reasoning_ce[-1] < REASONING_CE_BELOW < reasoning_ce[0], reasoning_ce
