"""The scripts in `examples/` run as a user would run them, and print what they promise."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CHECKPOINT = Path(__file__).parent / "data" / "checkpoint_v0_1_flat_layout"


def run_example(name: str, *args: str) -> str:
    result = subprocess.run(
        [sys.executable, str(EXAMPLES / name), *args],
        capture_output=True,
        text=True,
        timeout=900,
        env=dict(os.environ, HF_HUB_OFFLINE="1"),
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    return result.stdout


def test_built_dataset_trains_from_python_and_reports_both_loss_parts(tmp_path, tiny_backbone):
    dataset = tmp_path / "my_cot_dataset"
    built = run_example("build_cot_dataset.py", str(dataset), "--episodes", "2")
    assert "2 episodes, 48 frames" in built
    assert "plan: '1. reach the bowl\\n2. grasp the bowl" in built and "Gripper: OPEN" in built

    trained = run_example(
        "train_from_python.py",
        *("--dataset-root", str(dataset), "--backbone", str(tiny_backbone)),
        *("--steps", "2", "--output-dir", str(tmp_path / "run")),
    )
    assert (tmp_path / "run" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors").is_file()
    parts = re.search(r"loss ([0-9.]+) = 1.0 \* L1 \+ 0.1 \* CE: action L1 ([0-9.]+), reasoning CE ([0-9.]+)", trained)
    assert parts, trained[-2000:]
    loss, l1, ce = map(float, parts.groups())
    assert loss == pytest.approx(l1 + 0.1 * ce, abs=2e-4) and ce > 0


@pytest.mark.skipif("COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets")
def test_a_checkpoint_runs_in_libero_and_prints_its_plan_and_thinks(tmp_path):
    checkpoint = shutil.copytree(CHECKPOINT, tmp_path / "checkpoint")
    printed = run_example("run_in_libero.py", "--policy-path", str(checkpoint), "--steps", "10", "--image-size", "64")
    assert "task: pick up the black bowl between the plate and the ramekin and place it on the plate" in printed
    assert printed.count("--- chunk") == 2  # 10 steps: a chunk of 8 actions, then the next
    assert "PLAN:" in printed and printed.count("Gripper: ") == 2
