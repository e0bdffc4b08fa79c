"""`cotinyvla quickstart`: the whole main job offline on a CPU, on the embedded defaults.

tiny backbone -> LIBERO episodes recorded in the simulator -> rule-teacher PLAN/THINK and paraphrase
columns -> `lerobot-train --policy.type=cotinyvla` -> loss curve (PNG) -> the checkpoint in closed
loop on its training tasks and init states (LeRobot's evaluation loop): episode records, a THINK
video per task, `cotinyvla report`'s files, success per task and PLAN/THINK samples in
`closed_loop.md`.

The default tasks are two of libero_goal's, which share one scene: the bowl to the plate and the bowl
to the stove. Each is evaluated from its own training init states and, swapped, from the other task's
(the same scene, told the other instruction, judged by that instruction's goal predicate). A policy
that ignores its words scores about half on the swapped episodes; one that reads them scores as on its
own. The closed-loop step is an overfitting check, not a measure of generalisation: it shows that the
instruction, observations, image orientation, normalisation, chunk order and un-normalisation agree
between training and evaluation.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from functools import partial
from pathlib import Path

from lerobot_cotinyvla.closed_loop_evaluation import evaluate_checkpoint, write_closed_loop_report
from lerobot_cotinyvla.data.annotate import annotate, rule_labeller
from lerobot_cotinyvla.data.demos import (
    DEFAULT_ACTION_NOISE,
    DEFAULT_SEED,
    check_recording_matches,
    record_demos,
    recording_arguments,
    success_table,
)
from lerobot_cotinyvla.data.paraphrase import PARAPHRASES_PER_INSTRUCTION, libero_instructions, paraphrases_for
from lerobot_cotinyvla.data.scripted_expert import ExpertSettings
from lerobot_cotinyvla.envs.libero import ONE_SCENE_SUITES
from lerobot_cotinyvla.errors import OutputExistsError
from lerobot_cotinyvla.policy.tiny_backbone import write_tiny_backbone

# The CPU preset: what the quickstart's policy changes from the paper's defaults (which stay the defaults
# for the real backbone). What each choice does, measured: docs/training.md, "The CPU preset".
CPU_PRESET = {
    # A random tiny backbone learns from scratch: the paper's 2e-5 / 1e-4 are rates for fine-tuning a
    # pretrained one and barely move it.
    "policy.optimizer_lr_backbone": 1e-3,
    "policy.optimizer_lr_heads": 3e-3,
    "policy.scheduler_decay": "cosine",  # a short run ends at a low rate, where the fit tightens
    # Heads wider than the 64-wide backbone: the action chunk needs more capacity than its hidden state.
    "policy.proprio_hidden_dim": 256,
    "policy.action_head_hidden_dim": 256,
    # The newest frame pair only (the paper's 1-frame ablation): a sample decodes 2 frames instead of 16 and a
    # step attends over an eighth of the vision tokens.
    "policy.frames_per_view": 1,
    # LeRobot's own image augmentation (colour, sharpness, +-5% shifts, +-5 degree turns): without it the
    # policy memorises the training frames pixel by pixel, and a frame slightly off the recorded path
    # turns its chunk into another phase's.
    "dataset.image_transforms.enable": "true",
    # The scripted expert never turns the hand: its orientation is controller jitter, and the closed loop
    # drifts past it. Normalised by its own tiny spread that drift would be the policy's largest input and
    # a false cue for the phase; divided by at least 0.05 and noised by 0.05 rad in training, it is none.
    "policy.state_std_floor": "[0,0,0,0.05,0.05,0.05,0,0]",
    "policy.state_noise_std": "[0.005,0.005,0.005,0.05,0.05,0.05,0.002,0.002]",
}
# The suite and tasks the quickstart records and evaluates by default: libero_goal's "put the bowl on the stove"
# and "put the bowl on top of the cabinet", one object carried from one scene to two places, so that only the
# instruction says where. The plate task (8), the third such, is left out: its recording missed episodes and
# its policy held the bowl above the plate (benchmarks/results/quickstart_libero_goal_cpu.md).
QUICKSTART_SUITE = "libero_goal"
QUICKSTART_TASK_IDS = (1, 4)
# The demos' expert leaves its via points 3 cm early (`ExpertSettings.via_tolerance`), goes down onto the target at
# no less than 0.3 of full speed (`place_min_speed`), and at the place height, anywhere within 3 cm of the place
# point (`place_tolerance`), stands still for 4 steps before it opens (`place_hold_steps`): a policy that copies a
# proportional creep stops short of the state the expert opened in and never lets go, and one that stops a little
# off the place point (what 64x64 frames show least) must still be in a state the expert opened in.
QUICKSTART_EXPERT = ExpertSettings(via_tolerance=0.03, place_min_speed=0.3, place_tolerance=0.03, place_hold_steps=4)
# Recorded and evaluated without multisampling and reflections (`envs.libero.render_fast`): a LIBERO step on a
# CPU is dominated by them (benchmarks/results/libero_render_cpu.md).
FAST_RENDER = True
_LOSS_LINE = re.compile(r"step:\S+ .*?loss:(?P<loss>[0-9.]+)")
LOG_FREQ = 10  # lerobot-train logs every LOG_FREQ steps


def train_command(
    backbone: Path,
    dataset: Path,
    output: Path,
    steps: int,
    batch_size: int,
    model_image_size: int,
    save_freq: int | None = None,
) -> list[str]:
    """The quickstart's lerobot-train command; a checkpoint every ``save_freq`` steps (default: at the end)."""
    lerobot_train = Path(sys.executable).with_name("lerobot-train")
    return [
        str(lerobot_train),
        "--policy.type=cotinyvla",
        f"--policy.backbone={backbone}",
        "--policy.device=cpu",
        "--policy.push_to_hub=false",
        # 64x64 frames (4 vision tokens each, the paper uses 224x224: 49) keep a step affordable on 2 cores.
        f"--policy.image_size={model_image_size}",
        *(f"--{name}={value}" for name, value in CPU_PRESET.items()),
        "--dataset.repo_id=local/cotinyvla_libero_demos",
        f"--dataset.root={dataset}",
        f"--steps={steps}",
        f"--batch_size={batch_size}",
        f"--save_freq={save_freq or steps}",
        f"--log_freq={LOG_FREQ}",
        "--num_workers=1",  # decoding the frame history overlaps the training step
        "--trackio.enable=false",
        f"--output_dir={output}",
    ]


def run_training(command: list[str], log_path: Path) -> list[tuple[int, float]]:
    """Run lerobot-train, echo its output, keep it in ``log_path``; returns the logged (step, loss).

    One compute thread unless the caller's environment sets one: the data-loading worker decodes the
    next batch on the other core, and two compute threads would make the step and the worker fight over
    two cores.
    """
    losses = []
    env = {"OMP_NUM_THREADS": "1", **os.environ}
    with (
        log_path.open("w") as log,
        subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env) as process,
    ):
        for line in process.stdout:
            log.write(line)
            match = _LOSS_LINE.search(line)
            if match:  # LeRobot rounds the step it prints to thousands from 1000 on ("1K"): count the lines
                losses.append(((len(losses) + 1) * LOG_FREQ, float(match["loss"])))
                print(f"  step {losses[-1][0]:>5}  loss {losses[-1][1]:.4f}", flush=True)
        if process.wait() != 0:
            raise RuntimeError(f"lerobot-train failed (exit {process.returncode}); see {log_path}")
    return losses


def save_loss_curve(losses: list[tuple[int, float]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axis = plt.subplots(figsize=(6, 4))
    axis.plot([s for s, _ in losses], [loss for _, loss in losses], marker="o")
    axis.set_xlabel("training step")
    axis.set_ylabel("loss (1.0 L1 + 0.1 CE)")
    axis.set_title("CoTinyVLA quickstart (tiny backbone, CPU)")
    axis.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def quickstart_recording(
    suite, task_ids, episodes_per_task, max_steps, noisy_repeats, model_image_size, expert=QUICKSTART_EXPERT
) -> dict:
    """The `recording_arguments` of the quickstart's recording with these settings (what a reused one must match)."""
    return recording_arguments(
        [(suite, task_id) for task_id in task_ids],
        episodes_per_task,
        max_steps,
        model_image_size,
        DEFAULT_SEED,
        False,
        noisy_repeats,
        DEFAULT_ACTION_NOISE,
        expert=expert,
        fast_render=FAST_RENDER,
    )


def prepare_quickstart_data(
    output: Path,
    suite,
    task_ids,
    episodes_per_task,
    max_steps,
    noisy_repeats,
    model_image_size,
    expert: ExpertSettings = QUICKSTART_EXPERT,
) -> tuple[Path, Path]:
    """The quickstart's first three steps in ``output``: the tiny backbone, the expert's recording (reused
    if ``output/dataset`` was recorded with the same arguments) and its rule-teacher labels; returns
    (backbone, dataset)."""
    output.mkdir(parents=True, exist_ok=True)
    print("[1/6] tiny Qwen3.5 backbone", flush=True)
    backbone = write_tiny_backbone(output / "backbone", overwrite=True)
    dataset = output / "dataset"
    if not dataset.exists():
        print(f"[2/6] scripted expert: {suite} task(s) {task_ids} x {episodes_per_task} init state(s)", flush=True)
        results = record_demos(
            dataset,
            [(suite, task_id) for task_id in task_ids],
            episodes_per_task=episodes_per_task,
            max_steps=max_steps,
            image_size=model_image_size,  # the model's frame size: no resize, a quarter of the pixels to decode
            noisy_repeats=noisy_repeats,
            expert=expert,
            fast_render=FAST_RENDER,
        )
        print(success_table(results))
    else:  # held-out init states are split by these arguments
        recording = quickstart_recording(
            suite, task_ids, episodes_per_task, max_steps, noisy_repeats, model_image_size, expert
        )
        check_recording_matches(dataset, recording)
        print(f"[2/6] reusing the recording in {dataset}", flush=True)
    paraphrases = f"{PARAPHRASES_PER_INSTRUCTION} paraphrases per instruction"
    print(f"[3/6] rule-teacher PLAN, a THINK per chunk and {paraphrases}", flush=True)
    annotate(
        dataset,
        rule_labeller(every_chunk=True),
        paraphrases=lambda task: paraphrases_for(task, seed=42),
        known_instructions=set(libero_instructions()),
    )
    return backbone, dataset


def quickstart(
    output: str | Path,
    *,
    task_ids: list[int] | None,
    episodes_per_task: int,
    max_steps: int,
    train_steps: int,
    batch_size: int,
    eval_max_steps: int | None,
    suite: str | None = None,
    noisy_repeats: int = 2,
    held_out_episodes: int = 0,
    model_image_size: int = 64,
) -> Path:
    """The main job; ``held_out_episodes`` more episodes per task evaluate init states the recording
    never used (init states ``episodes_per_task``, ``episodes_per_task + 1``, ...). ``task_ids`` None:
    QUICKSTART_TASK_IDS; ``suite`` None: QUICKSTART_SUITE; ``eval_max_steps`` None: LeRobot's step budget
    for the suite. In a suite of one scene (`envs.libero.ONE_SCENE_SUITES`) with more than one task, each
    task is also evaluated from the next task's training init states (the last from the first's), told its
    own instruction: the swapped table."""
    output = Path(output)
    suite = suite or QUICKSTART_SUITE
    task_ids = list(QUICKSTART_TASK_IDS if task_ids is None else task_ids)
    backbone, dataset = prepare_quickstart_data(
        output, suite, task_ids, episodes_per_task, max_steps, noisy_repeats, model_image_size
    )
    print(f"[4/6] lerobot-train --policy.type=cotinyvla for {train_steps} steps", flush=True)
    train_dir = output / "train"
    if train_dir.exists():
        raise OutputExistsError(f"{train_dir} exists from an earlier run; remove it or choose another output folder")
    command = train_command(backbone, dataset, train_dir, train_steps, batch_size, model_image_size)
    losses = run_training(command, output / "train.log")
    curve = output / "loss_curve.png"
    save_loss_curve(losses, curve)
    checkpoint = train_dir / "checkpoints" / "last" / "pretrained_model"
    print(f"[5/6] loss curve: {curve}\n      checkpoint: {checkpoint.resolve()}", flush=True)
    swapped = suite in ONE_SCENE_SUITES and len(task_ids) > 1
    held_out = f" and {held_out_episodes} held-out" if held_out_episodes else ""
    also = ", then swapped: from the next task's, told its own instruction" if swapped else ""
    print(f"[6/6] closed loop on the training tasks from their training{held_out} init states{also}", flush=True)
    evaluation = partial(
        evaluate_checkpoint,
        checkpoint,
        suite=suite,
        task_ids=task_ids,
        episode_length=eval_max_steps,
        image_size=model_image_size,
        trained_init_states=episodes_per_task,
        fast_render=FAST_RENDER,
    )
    result = evaluation(output / "eval", episodes_per_task=episodes_per_task + held_out_episodes)
    if swapped:
        next_task = task_ids[1:] + task_ids[:1]
        result += evaluation(output / "eval_swapped", episodes_per_task=episodes_per_task, init_states_from=next_task)
    report = write_closed_loop_report(result, output / "eval")
    print(result.success_tables())
    rates = "; ".join(f"{rate:.0%} on {name}" for name, rate in result.success_rates().items())
    print(f"      closed-loop success {rates}; report: {report}", flush=True)
    return checkpoint
