"""A closed-loop test that can fail: a policy trained by `lerobot-train` must solve its task in `lerobot-eval`.

The smallest honest setting: one libero_spatial task, one scripted-expert demonstration from init state
0, the quickstart's CPU preset and labels, then `lerobot-eval` on the paper's protocol config from the
same init state. A policy that replays nothing but what it observes solves it only if observations,
image orientation, normalisation, chunk order and un-normalisation agree between training and
evaluation.

Slow, and not passing yet: measured on 2 cores with the earlier 8 + 8-frame preset (8.6 minutes), the
400 training steps reach an action L1 of 0.039 and a reasoning CE of 0.15; in closed loop the gripper
closes twice on the bowl's side and once on nothing, and the THINK stays at PLAN step 1. With the
current preset (1 + 1 frames, image augmentation) it takes 4.1 minutes and fails too: at step 296 the
fingers are closed on nothing (a 0.1 cm gap) and the THINK holds PLAN step 3, the lift
(docs/training.md, "The CPU preset"). With the state floor and noise of the preset (the orientation
cue removed) it took 6.5 minutes beside another training and failed again the same way: at step 296
the fingers are closed on nothing (a 0.1 cm gap) and the THINK holds PLAN step 3, the lift. It joins
the default run once a preset passes it within CI's budget; the target is not lowered here.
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
TRAINING_STEPS = 400  # batch 8: about 26 epochs over the demonstration's frames
IMAGE_SIZE = 64


@pytest.mark.slow
def test_a_policy_trained_on_one_demonstration_solves_its_task_in_lerobot_eval(tiny_backbone, tmp_path):
    dataset = tmp_path / "dataset"
    (demo,) = record_demos(
        dataset, [("libero_spatial", 0)], max_steps=250, image_size=IMAGE_SIZE, expert=QUICKSTART_EXPERT
    )
    assert demo.success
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
        "--env.task_ids=[0]",
        "--env.episode_length=300",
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
