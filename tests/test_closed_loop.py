"""A closed-loop test that can fail: a policy trained by `lerobot-train` must solve its task in `lerobot-eval`.

The smallest honest setting: one libero_spatial task, the scripted expert's demonstration from init state
0 with two DART repeats (recorded and evaluated with the fast renderer), the quickstart's CPU preset and
labels, then `lerobot-eval` on the paper's protocol config from the same init state, within LeRobot's
280-step budget for libero_spatial. A policy that replays nothing but what it observes solves it only if
observations, image orientation, normalisation and un-normalisation agree between training and
evaluation.

On the machine of its first runs it passed (solved in 107 env steps; 8.8 minutes in all, beside another job
on 2 cores) with the quickstart's expert, which goes down onto the target at no less than 0.3 of full speed
and opens at the place height (`ExpertSettings.place_min_speed`), and recordings that go on through the
release; with the earlier proportional approach the policy crept down onto the plate and never opened
(docs/training.md, "The CPU preset"). Breaks measured on its checkpoint with this test's lerobot-eval
flags: frames flipped in the preprocessor (image orientation) 0/1, the action un-normalisation removed
from the saved postprocessor 0/1. The chunk executed in reverse order still solves the episode (116
steps): the order of 8 actions within 0.4 s does not decide it. So the test also feeds the clean
demonstration's observations to the saved policy, step by step through `select_action` as lerobot-eval
does, and asserts that the actions it executes follow the demonstrated order: each executed chunk is
closer to the recorded actions of its steps than the same chunk reversed (on a 1500-step checkpoint: mean
L1 0.035 in order against 0.059 reversed; with `next_actions` queueing each chunk reversed, 0.059 against
0.035, and the test fails).

It is marked slow, out of the default run, because its outcome depends on the machine: on a 2-core AMD
EPYC (no AVX-512) the same commit, recording and labels trained to a checkpoint (the loss curve the same
to three decimals for the first 80 steps, then drifting with the kernels' rounding) that closed its
fingers on nothing at env step 32 and failed, 0/1, with this commit's code and with the previous one's.
With the quickstart's later expert (it opens within 3 cm of the place point after a 4-step hold) it passes
on that machine too (solved in 131 steps; 11.3 minutes beside another test run). Two machines and one run
each are not yet a margin a CI gate can rest on; docs/training.md has the runs.
"""

import json
import os
from pathlib import Path

import pytest
import torch
from helpers import run_lerobot_eval
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import get_policy_class, make_pre_post_processors

from lerobot_cotinyvla.data.annotate import annotate, rule_labeller
from lerobot_cotinyvla.data.demos import record_demos
from lerobot_cotinyvla.data.paraphrase import libero_instructions, paraphrases_for
from lerobot_cotinyvla.quickstart import QUICKSTART_EXPERT, run_training, train_command

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        "COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets (../shared/libero-assets)"
    ),
]
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TRAINING_STEPS = 1500
IMAGE_SIZE = 64
TASK = 0


def executed_on_the_demonstration(checkpoint: Path, dataset: Path) -> tuple[torch.Tensor, torch.Tensor, int]:
    """The actions the saved policy executes fed episode 0's recorded observations one env step at a time
    (loaded and called as lerobot-eval does), the recorded actions, and the steps each chunk is executed."""
    config = PreTrainedConfig.from_pretrained(checkpoint)
    config.device = "cpu"
    policy = get_policy_class(config.type).from_pretrained(checkpoint, config=config).eval()
    preprocessor, postprocessor = make_pre_post_processors(config, pretrained_path=str(checkpoint))
    demonstration = LeRobotDataset("local/closed_loop", root=dataset, episodes=[0])
    executed, recorded = [], []
    with torch.no_grad():
        for index in range(len(demonstration)):
            frame = demonstration[index]
            observation = {key: frame[key][None] for key in config.input_features}
            executed.append(postprocessor(policy.select_action(preprocessor({**observation, "task": [frame["task"]]}))))
            recorded.append(frame["action"])
    return torch.cat(executed), torch.stack(recorded), config.n_action_steps


def test_a_policy_trained_on_one_demonstration_solves_its_task_in_lerobot_eval(tiny_backbone, tmp_path):
    dataset = tmp_path / "dataset"
    demos = record_demos(
        dataset,
        [("libero_spatial", TASK)],
        max_steps=250,
        image_size=IMAGE_SIZE,
        noisy_repeats=2,
        expert=QUICKSTART_EXPERT,
        fast_render=True,
    )
    assert all(demo.success for demo in demos)
    annotate(
        dataset,
        rule_labeller(every_chunk=True),
        paraphrases=lambda task: paraphrases_for(task, seed=42),
        known_instructions=set(libero_instructions()),
    )
    train = tmp_path / "train"
    run_training(train_command(tiny_backbone, dataset, train, TRAINING_STEPS, 8, IMAGE_SIZE), tmp_path / "train.log")
    flags = [
        f"--config_path={CONFIGS / 'env' / 'libero_spatial.yaml'}",
        f"--policy.path={train / 'checkpoints' / 'last' / 'pretrained_model'}",
        "--policy.device=cpu",
        f"--env.task_ids=[{TASK}]",
        "--env.episode_length=280",
        "--env.fast_render=true",
        f"--env.observation_height={IMAGE_SIZE}",
        f"--env.observation_width={IMAGE_SIZE}",
        f"--env.records_dir={tmp_path / 'eval' / 'records'}",
        "--env.think_videos=none",
        "--eval.n_episodes=1",
        f"--output_dir={tmp_path / 'eval'}",
    ]
    executed, recorded, steps_per_chunk = executed_on_the_demonstration(
        train / "checkpoints" / "last" / "pretrained_model", dataset
    )
    chunks = len(executed) // steps_per_chunk * steps_per_chunk
    in_order = (executed[:chunks] - recorded[:chunks]).abs().mean()
    reversed_chunks = executed[:chunks].reshape(-1, steps_per_chunk, 7).flip(1).reshape(chunks, 7)
    assert in_order < (reversed_chunks - recorded[:chunks]).abs().mean(), "the chunk is executed out of order"
    run_lerobot_eval(flags, timeout=900)
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    (record,) = [json.loads(line) for line in (tmp_path / "eval" / "records" / "episodes.jsonl").open()]
    assert record["init_state"] == 0
    assert info["overall"]["pc_success"] == 100.0, f"not solved in {record['steps']} steps: {record['chunks'][-1]}"
