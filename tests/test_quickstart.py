"""The README's main job, shortened: record in the simulator, annotate, train, plot, checkpoint."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from lerobot_cotinyvla.data.cot_columns import CoTLabelIndex
from lerobot_cotinyvla.data.paraphrase import PARAPHRASES_PER_INSTRUCTION
from lerobot_cotinyvla.eval.episode_records import read_records
from lerobot_cotinyvla.quickstart import QUICKSTART_SUITE, QUICKSTART_TASK_IDS
from lerobot_cotinyvla.reasoning import parse_plan, parse_think

pytestmark = pytest.mark.skipif(
    "COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets (../shared/libero-assets)"
)


def run_quickstart(output: Path, *options: str, timeout: int) -> subprocess.CompletedProcess:
    command = [str(Path(sys.executable).with_name("cotinyvla")), "quickstart", "--output", str(output), *options]
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=timeout, env=dict(os.environ, HF_HUB_OFFLINE="1")
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    return result


def test_quickstart_runs_end_to_end(tmp_path):
    """The default tasks, one same-scene pair of libero_goal's: each is evaluated from its training init state,
    a held-out one and, swapped, from the other task's training init state told its own instruction."""
    output = tmp_path / "qs"
    result = run_quickstart(
        output,
        "--episodes-per-task",
        "1",
        "--max-steps",
        "200",
        "--steps",
        "10",
        "--batch-size",
        "2",
        "--eval-max-steps",
        "40",
        "--held-out-episodes",
        "1",
        "--noisy-repeats",
        "0",
        timeout=900,
    )
    first, second = QUICKSTART_TASK_IDS
    assert (output / "loss_curve.png").stat().st_size > 1000
    checkpoint = output / "train" / "checkpoints" / "last" / "pretrained_model"
    assert (checkpoint / "model.safetensors").is_file()
    assert str(checkpoint.resolve()) in result.stdout
    for task in (first, second):  # the expert's episodes succeeded
        assert re.search(rf"\| {QUICKSTART_SUITE} \| {task} \| put the bowl .* \| 1/1 \|", result.stdout)
    labels = CoTLabelIndex.from_dataset(output / "dataset").labels(0, 0.0)
    assert labels.plan.startswith("1. reach the bowl") and labels.think.startswith("Phase: step 1:")
    assert len(labels.paraphrases) == PARAPHRASES_PER_INSTRUCTION
    report = (output / "eval" / "closed_loop.md").read_text()
    training, rest = report.split("Episodes from held-out init states:")
    held_out, swapped = rest.split("Episodes from training init states of another task, swapped instructions:")
    for part in (training, held_out, swapped):
        for task in (first, second):
            assert re.search(rf"\| {QUICKSTART_SUITE} \| {task} \| put the bowl .* \| [01]/1 \|", part)
    assert re.search(
        r"closed-loop success \d+% on training init states; \d+% on held-out init states; "
        r"\d+% on training init states of another task, swapped instructions",
        result.stdout,
    )
    info = json.loads((output / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 4
    video = f"records/videos/{QUICKSTART_SUITE}_task{first}_episode0.mp4"
    assert f"PLAN (THINK video: {video}):" in report
    assert "THINK of chunk 2:" in report  # 40 steps: five chunks
    assert (output / "eval" / video).stat().st_size > 1000
    own = read_records(output / "eval" / "records")
    assert [(r["task_id"], r["init_state_task_id"], r["init_state"], len(r["chunks"])) for r in own] == [
        (task, task, state, 5) for task in sorted((first, second)) for state in (0, 1)
    ]
    assert [r["success"] for r in own] == [s for task in info["per_task"] for s in task["metrics"]["successes"]]
    swapped_records = read_records(output / "eval_swapped" / "records")
    assert sorted((r["task_id"], r["init_state_task_id"], r["init_state"]) for r in swapped_records) == sorted(
        [(first, second, 0), (second, first, 0)]
    )
    instructions = {r["task_id"]: r["task"] for r in own}
    assert all(r["task"] == instructions[r["task_id"]] for r in swapped_records)  # told its own instruction
    assert f"task {first} from init state 0 of task {second}" in report
    assert f"task {second} from init state 0 of task {first}" in report
    summary = (output / "eval" / "report" / "report.md").read_text()
    assert f"| {QUICKSTART_SUITE} | {first} |" in summary and "## Reasoning consistency" in summary


@pytest.mark.slow
def test_libero_object_policy_is_evaluated_on_init_states_it_never_saw(tmp_path):
    """A held-out run (benchmarks/results/training_runs_cpu.json): two libero_object tasks, three
    recorded init states each, evaluated on those and on one more per task; whatever the success, both
    rates are measured and reported apart."""
    output = tmp_path / "object"
    options = [
        "--suite",
        "libero_object",
        "--task-ids",
        "0",
        "1",
        "--episodes-per-task",
        "3",
        "--held-out-episodes",
        "1",
    ]
    options += ["--max-steps", "250", "--steps", "400", "--batch-size", "4", "--eval-max-steps", "250"]
    options += ["--noisy-repeats", "0"]  # the run measured in training_runs_cpu.json
    result = run_quickstart(output, *options, timeout=3600)
    report = (output / "eval" / "closed_loop.md").read_text()
    training, held_out = report.split("Episodes from held-out init states:")
    for task in (0, 1):
        assert re.search(rf"\| libero_object \| {task} \| .* \| [0-3]/3 \|", training)
        assert re.search(rf"\| libero_object \| {task} \| .* \| [01]/1 \|", held_out)
    assert re.search(r"closed-loop success \d+% on training init states; \d+% on held-out init states", result.stdout)
    records = read_records(output / "eval" / "records")
    assert [(r["task_id"], r["init_state"]) for r in records] == [(t, i) for t in (0, 1) for i in range(4)]


def repeats_a_word_three_times(text: str) -> bool:
    words = text.split()
    return any(words[i] == words[i + 1] == words[i + 2] for i in range(len(words) - 2))


@pytest.mark.slow
def test_the_quickstart_with_its_defaults_solves_3_of_4_in_each_table(tmp_path):
    """The main job's target: at least 3 of the 4 episodes from the training init states and 3 of the 4 swapped
    (each task from the other's init states, told its own instruction), every PLAN and THINK a well-formed span
    of the teacher's and every PLAN the one of the instruction it was told; slow because it is that run
    (benchmarks/results/newcomer_timings_cpu.md)."""
    output = tmp_path / "qs"
    run_quickstart(output, timeout=3600)
    info = json.loads((output / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 4
    teacher = CoTLabelIndex.from_dataset(output / "dataset")
    episodes = LeRobotDatasetMetadata("local/cotinyvla_libero_demos", root=output / "dataset").episodes
    plans = {  # the teacher's PLAN of each instruction
        tasks[0]: parse_plan(teacher.labels(episode, 0.0).plan)
        for episode, tasks in zip(episodes["episode_index"], episodes["tasks"], strict=True)
    }
    assert len(set(map(tuple, plans.values()))) == len(QUICKSTART_TASK_IDS)
    for table in ("eval", "eval_swapped"):
        records = read_records(output / table / "records")
        for record in records:
            assert parse_plan(record["plan"]) == plans[record["task"]], record["task"]
            for chunk in record["chunks"]:
                parse_think(chunk["think"], len(plans[record["task"]]))
                assert not repeats_a_word_three_times(chunk["think"]), chunk["think"]
        outcomes = [(r["task_id"], r["init_state_task_id"], r["init_state"], r["steps"]) for r in records]
        assert len(records) == 4 and sum(r["success"] for r in records) >= 3, (table, outcomes)
