"""A closed-loop test that can fail: a policy trained by `lerobot-train` must solve its task in `lerobot-eval`.

The smallest honest setting: one libero_spatial task, the scripted expert's demonstration from init state
0 with two DART repeats (recorded and evaluated with the fast renderer), the quickstart's CPU preset and
labels, then `lerobot-eval` on the paper's protocol config from the same init state, within LeRobot's
280-step budget for libero_spatial. A policy that replays nothing but what it observes solves it only if
observations, image orientation, normalisation and un-normalisation agree between training and
evaluation.

It passes (solved in 107 env steps; 8.8 minutes in all, beside another job on 2 cores) with the
quickstart's expert, which goes down onto the target at no less than 0.3 of full speed and opens at the
place height (`ExpertSettings.place_min_speed`), and recordings that go on through the release; with the
earlier proportional approach the policy crept down onto the plate and never opened
(docs/training.md, "The CPU preset"). Breaks measured on its checkpoint with this test's lerobot-eval
flags: frames flipped in the preprocessor (image orientation) 0/1, the action un-normalisation removed
from the saved postprocessor 0/1; the chunk executed in reverse order still solves it (116 steps), so the
order of 8 actions within a 0.4 s chunk is not what this test guards.
"""

import json
import os
from pathlib import Path

import pytest
from helpers import run_lerobot_eval

from lerobot_cotinyvla.data.annotate import annotate, rule_labeller
from lerobot_cotinyvla.data.demos import record_demos
from lerobot_cotinyvla.data.paraphrase import libero_instructions, paraphrases_for
from lerobot_cotinyvla.quickstart import QUICKSTART_EXPERT, run_training, train_command

pytestmark = pytest.mark.skipif(
    "COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets (../shared/libero-assets)"
)
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
TRAINING_STEPS = 1500
IMAGE_SIZE = 64
TASK = 0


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
    run_lerobot_eval(flags, timeout=900)
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    (record,) = [json.loads(line) for line in (tmp_path / "eval" / "records" / "episodes.jsonl").open()]
    assert record["init_state"] == 0
    assert info["overall"]["pc_success"] == 100.0, f"not solved in {record['steps']} steps: {record['chunks'][-1]}"
