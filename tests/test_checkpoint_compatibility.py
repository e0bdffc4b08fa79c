"""A checkpoint saved by an earlier release loads through LeRobot's factory and acts as it did then.

`tests/data/checkpoint_v0_1_flat_layout/` was written by version 0.1.0 before its modules moved into
subpackages (policy weights, the `backbone/` folder, both processor pipelines), together with the
PLANs, THINKs and actions that policy produced for nine fixed observations. Its `backbone` field
points at a folder that no longer exists, so loading must use the checkpoint's own copy.
"""

import json
import shutil
from pathlib import Path

import torch
from helpers import env_observation
from lerobot.configs import PreTrainedConfig
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

CHECKPOINT = Path(__file__).parent / "data" / "checkpoint_v0_1_flat_layout"


def test_a_checkpoint_from_the_flat_layout_gives_its_recorded_plans_thinks_and_actions(tmp_path):
    checkpoint = shutil.copytree(CHECKPOINT, tmp_path / "checkpoint")  # loading must not write into tests/data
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
