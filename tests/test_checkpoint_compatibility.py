"""A checkpoint saved by an earlier release loads through LeRobot's factory and acts as it did then.

`tests/data/checkpoint_v0_1_flat_layout/` was written by version 0.1.0 before its modules moved into
subpackages (policy weights, the `backbone/` folder, both processor pipelines), together with the
PLANs, THINKs and actions that policy produced for nine fixed observations. Its `backbone` field
points at a folder that no longer exists, so loading must use the checkpoint's own copy.

`tests/data/checkpoint_v0_2_lerobot_0_6/` is a `lerobot-train` checkpoint of version 0.2.0 on LeRobot
0.6.1 (`tests/data/lerobot_0_6_references/README.md`): `dtype` a string in its `config.json`, and a
`train_config.json` that names `--optimizer.type=adamw_fused` and a `wandb` section.
"""

import json
import shutil
from dataclasses import asdict
from pathlib import Path

import pytest
import torch
from lerobot.configs import PreTrainedConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from tests.support.batches import env_observation

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("name", ["checkpoint_v0_1_flat_layout", "checkpoint_v0_2_lerobot_0_6"])
def test_a_checkpoint_of_an_earlier_release_gives_its_recorded_plans_thinks_and_actions(name, tmp_path):
    checkpoint = shutil.copytree(DATA / name, tmp_path / "checkpoint")  # loading must not write into tests/data
    expected = json.loads((checkpoint / "expected_outputs.json").read_text())
    config = PreTrainedConfig.from_pretrained(checkpoint)
    config.device = "cpu"
    policy = get_policy_class(config.type).from_pretrained(checkpoint, config=config)
    preprocessor, postprocessor = make_pre_post_processors(config, pretrained_path=str(checkpoint))
    policy.eval()
    with torch.no_grad():
        actions = [postprocessor(policy.select_action(preprocessor(env_observation(seed=s)))) for s in range(9)]
    torch.testing.assert_close(torch.cat(actions), torch.tensor(expected["actions"]), rtol=0, atol=1e-5)
    assert [r.plan for r in policy.chunk_records[0]] == expected["plans"]
    assert [r.think for r in policy.chunk_records[0]] == expected["thinks"]


def test_the_train_config_of_a_lerobot_0_6_checkpoint_parses_with_its_fused_adamw(tmp_path):
    """`--resume=true` parses a checkpoint's train_config.json first: 0.2.0's names the optimizer
    `adamw_fused`, which now reads as LeRobot's AdamW with `fused=True`, the policy's preset."""
    checkpoint = shutil.copytree(DATA / "checkpoint_v0_2_lerobot_0_6", tmp_path / "checkpoint")
    train_config = TrainPipelineConfig.from_pretrained(checkpoint)
    assert train_config.policy.dtype == torch.float32
    assert not train_config.trackio.enable  # its `wandb.enable=false`, carried over by LeRobot
    assert asdict(train_config.optimizer) == asdict(train_config.policy.get_optimizer_preset())
    optimizer = train_config.optimizer.build([torch.nn.Parameter(torch.zeros(2))])
    assert optimizer.defaults["fused"] is True
    assert optimizer.defaults["lr"] == 1e-4 and optimizer.defaults["weight_decay"] == 0.01
