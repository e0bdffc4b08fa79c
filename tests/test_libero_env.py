"""LeRobot's LIBERO env on the offline assets, driven by CoTinyVLA (the real simulator, rendered on the CPU)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from conftest import policy_features

from lerobot_cotinyvla.envs.libero import make_task_env, policy_observation, prepare_libero
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors

pytestmark = pytest.mark.skipif(
    "COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets (../shared/libero-assets)"
)


@pytest.fixture(scope="module")
def libero_policy(tiny_backbone, tmp_path_factory):
    """A tiny policy saved with its processors, the way lerobot-train leaves a checkpoint."""
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig

    config = CoTinyVLAConfig(
        backbone=str(tiny_backbone),
        device="cpu",
        push_to_hub=False,
        input_features=policy_features(image_size=96),
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        proprio_hidden_dim=32,
        action_head_hidden_dim=32,
        max_plan_tokens=8,
        max_think_tokens=8,
    )
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"min": -torch.ones(7), "max": torch.ones(7)},
    }
    torch.manual_seed(0)
    policy = CoTinyVLAPolicy(config).eval()
    preprocessor, postprocessor = make_cotinyvla_pre_post_processors(config, stats)
    folder = tmp_path_factory.mktemp("libero") / "checkpoint"
    policy.save_pretrained(folder)
    preprocessor.save_pretrained(folder)
    postprocessor.save_pretrained(folder)
    return policy, preprocessor, postprocessor, folder


def test_policy_returns_valid_actions_for_libero_observations(libero_policy):
    policy, preprocessor, postprocessor, _ = libero_policy
    env, env_preprocessor = make_task_env("libero_spatial", 0, image_size=96)
    try:
        raw, _ = env.reset(seed=0)
        policy.reset()
        for _ in range(3):
            observation = policy_observation(raw, env_preprocessor)
            assert observation["observation.state"].shape == (1, 8)
            observation["task"] = [env.task_description]
            action = postprocessor(policy.select_action(preprocessor(observation)))
            assert action.shape == (1, 7) and bool((action.abs() <= 1.0).all())
            raw, _, _, _, _ = env.step(action[0].numpy())
        assert isinstance(raw["pixels"]["image"], np.ndarray) and raw["pixels"]["image"].std() > 0
    finally:
        env.close()


@pytest.mark.parametrize("batch_size", [1, 2])
def test_lerobot_eval_runs_a_libero_episode_with_a_cotinyvla_checkpoint(libero_policy, tmp_path, batch_size):
    *_, folder = libero_policy
    # The batched run also compiles its generation passes (traced by the eager backend on the CPU),
    # under lerobot-eval's inference mode.
    compiled = ["--policy.compile_generation=true", "--policy.compile_backend=eager"] if batch_size > 1 else []
    prepare_libero()
    command = [
        str(Path(sys.executable).with_name("lerobot-eval")),
        f"--policy.path={folder}",
        "--policy.device=cpu",
        "--env.type=libero",
        "--env.task=libero_spatial",
        "--env.task_ids=[0]",
        "--env.episode_length=10",
        "--env.observation_height=96",
        "--env.observation_width=96",
        f"--eval.n_episodes={batch_size}",
        f"--eval.batch_size={batch_size}",
        "--policy.test_time_intervention=occlude_wrist",  # intervention fields reach the policy from the CLI
        f"--output_dir={tmp_path / 'eval'}",
        *compiled,
    ]
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=900, env=dict(os.environ, HF_HUB_OFFLINE="1")
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == batch_size
    compiling = "generation passes compile with torch.compile(backend='eager', mode=None)"
    assert (compiling in result.stdout + result.stderr) == bool(compiled)
