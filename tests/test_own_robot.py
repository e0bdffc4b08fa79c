"""A user's own robot: an SO-101 recording is annotated with PLAN/THINK from its profile alone and trains
with the reasoning in the loss (`docs/own_robot.md`)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

from lerobot_cotinyvla.data.cot_columns import CoTLabelIndex
from lerobot_cotinyvla.reasoning import GripperState, parse_plan, parse_think
from tests.support.cli_runs import run_offline, so101_training_args
from tests.support.tiny_datasets import SO101_TASKS, build_so101_dataset

COTINYVLA = str(Path(sys.executable).with_name("cotinyvla"))
LEROBOT_TRAIN = str(Path(sys.executable).with_name("lerobot-train"))


def test_the_so101_profile_gives_thinks_that_follow_its_gripper(so101_annotated):
    """The builder's gripper is open (70) for the first 30% of an episode, on the brick (6) until 75%,
    open again after: THINK's Gripper and Phase must say so, from gripper.pos in percent."""
    for episode, rows in CoTLabelIndex.from_dataset(so101_annotated).rows_by_episode.items():
        plan = parse_plan(next(r["content"] for r in rows if r["style"] == "plan"))
        assert plan[0] == ("reach the pink lego brick" if episode % 2 == 0 else "reach the red cube")
        thinks = [(r["timestamp"], parse_think(r["content"], len(plan))) for r in rows if r["style"] == "subtask"]
        assert len(thinks) == 8  # 60 frames: 8 chunks of 8, each labelled
        for timestamp, think in thinks:
            frame = round(timestamp * 30)
            holding = 18 <= frame < 45
            assert think.gripper is (GripperState.CLOSED if holding else GripperState.OPEN), (frame, think)
            assert (3 <= think.step <= 5) if holding else think.step in (1, 2, 6), (frame, think)


def test_the_lexicon_paraphrases_free_text_pick_and_place(so101_annotated):
    index = CoTLabelIndex.from_dataset(so101_annotated)
    assert index.episodes_without_paraphrases() == []
    paraphrases = index.labels(0, 0.0).paraphrases
    assert len(set(paraphrases)) == 20 and SO101_TASKS[0] not in paraphrases
    assert all("lego brick" in p and "box" in p for p in paraphrases)


def test_lerobot_train_keeps_plan_and_think_in_the_loss_on_so101(so101_trained):
    """The checkpoint of this run is the one tests/test_robot_runtime.py drives the simulated SO-101 with."""
    checkpoint, output = so101_trained
    ce = [float(v) for v in re.findall(r"reasoning_ce:([0-9.]+)", output)]
    tokens = [int(v) for v in re.findall(r"reasoning_tokens:(\d+)", output)]
    assert len(ce) == 2 and all(value > 0 for value in ce)
    assert len(tokens) == 2 and all(count > 0 for count in tokens)
    saved = json.loads((checkpoint / "config.json").read_text())
    assert (saved["use_plan"], saved["use_think"], saved["paraphrase_prob"]) == (True, True, 0.8)
    assert (saved["state_dim"], saved["action_dim"]) == (6, 6)


def test_training_names_the_instructions_the_lexicon_could_not_paraphrase(tmp_path, tiny_backbone):
    """`fetch` is a verb the rule teacher reads but the paraphrase lexicon has none for: annotate labels
    PLAN/THINK, lists the instruction, and lerobot-train with paraphrase_prob > 0 refuses it by name."""
    tasks = [SO101_TASKS[0], "fetch the sponge and drop it in the bin"]
    root = build_so101_dataset(tmp_path / "so101", episodes=2, frames=24, tasks=tasks)
    annotated = run_offline(COTINYVLA, "annotate", root)
    assert annotated.returncode == 0, annotated.stderr[-3000:]
    assert "no paraphrases for 'fetch the sponge and drop it in the bin' (episode(s) [1])" in annotated.stderr
    assert CoTLabelIndex.from_dataset(root).episodes_without_paraphrases() == [1]
    result = run_offline(LEROBOT_TRAIN, *so101_training_args(root, tiny_backbone, tmp_path / "run"), cwd=tmp_path)
    assert result.returncode != 0
    assert re.search(
        r"paraphrase_prob=0.8 but dataset local/so101_test has no paraphrase \('task_aug'\) rows to swap in for "
        r"1 episode\(s\), instruction\(s\) \['fetch the sponge and drop it in the bin'\]",
        result.stdout + result.stderr,
    )
