"""LeRobot's and CoTinyVLA's console scripts of this venv, run in fresh processes offline, and the flags of the
tests' tiny training runs."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from tests.support.tiny_datasets import SO101_CAMERAS

LEROBOT_TRAIN = str(Path(sys.executable).with_name("lerobot-train"))
LEROBOT_EVAL = str(Path(sys.executable).with_name("lerobot-eval"))


def local_training_args(dataset_root) -> list[str]:
    """`lerobot-train` flags for the tests' local dataset: no Hub, no Trackio, batch 2, a log line per step."""
    return [
        "--policy.push_to_hub=false",
        "--dataset.repo_id=local/cotinyvla_test",
        f"--dataset.root={dataset_root}",
        "--batch_size=2",
        "--num_workers=0",
        "--trackio.enable=false",
        "--log_freq=1",
    ]


def tiny_policy_args(backbone) -> list[str]:
    """`lerobot-train` flags for a fresh tiny CoTinyVLA on the CPU (64x64 frames, narrow heads)."""
    return [
        "--policy.type=cotinyvla",
        f"--policy.backbone={backbone}",
        "--policy.device=cpu",
        "--policy.image_size=64",
        "--policy.proprio_hidden_dim=32",
        "--policy.action_head_hidden_dim=32",
    ]


def so101_training_args(root: Path, backbone: Path, output_dir: Path, steps: int = 2) -> list[str]:
    """`lerobot-train` flags for the tests' SO-101 recording: its own camera names, PLAN/THINK and the
    paraphrase swap left at the paper's defaults; one frame per view and short decoding caps, so a robot
    run of the checkpoint takes a few chunks in seconds."""
    return [
        *tiny_policy_args(backbone),
        f"--policy.third_person_camera={SO101_CAMERAS[0]}",
        f"--policy.wrist_camera={SO101_CAMERAS[1]}",
        "--policy.frames_per_view=1",
        "--policy.max_plan_tokens=8",
        "--policy.max_think_tokens=8",
        "--policy.max_think_slot_tokens=2",
        "--policy.push_to_hub=false",
        "--dataset.repo_id=local/so101_test",
        f"--dataset.root={root}",
        "--batch_size=2",
        "--num_workers=0",
        "--trackio.enable=false",
        "--log_freq=1",
        f"--steps={steps}",
        f"--save_freq={steps}",
        f"--output_dir={output_dir}",
    ]


def run_offline(program: str, *args, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """A console script of this venv in a fresh process, offline; the caller asserts on its result."""
    return subprocess.run(
        [program, *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=900,
        env=dict(os.environ, HF_HUB_OFFLINE="1"),
    )


def run_lerobot_train(args: list[str], cwd: Path) -> str:
    """`lerobot-train ARGS` in a fresh process, offline; its output, or the test fails with the output's tail."""
    result = run_offline(LEROBOT_TRAIN, *args, cwd=cwd)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output[-4000:]
    return output


def run_lerobot_eval(flags: list[str], timeout: int = 1800) -> subprocess.CompletedProcess:
    """`lerobot-eval FLAGS` in a fresh process, offline; fails the test with its output's tail on an error."""
    result = subprocess.run(
        [LEROBOT_EVAL, *flags],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, HF_HUB_OFFLINE="1"),
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    return result


def logged(output: str, key: str, lines: int) -> list[float]:
    """The values of ``key`` on lerobot-train's log lines; there must be one per logged step."""
    values = [float(v) for v in re.findall(rf"{key}:([0-9.]+)", output)]
    assert len(values) == lines, f"{key}: expected on {lines} log line(s), found {len(values)}"
    return values
