"""Robot profiles: the gripper read from the state by robot_type, and `cotinyvla annotate` refusing what a
profile cannot read, naming the field and what it found, with nothing written into the dataset."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from datasets_for_tests import SO101_TASKS, build_so101_dataset

from lerobot_cotinyvla.reasoning import GripperState
from lerobot_cotinyvla.robot_profiles import PROFILES

COTINYVLA = str(Path(sys.executable).with_name("cotinyvla"))


def annotate(root: Path, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [COTINYVLA, "annotate", str(root), *flags],
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ, HF_HUB_OFFLINE="1"),
    )


def snapshot(folder: Path) -> dict:
    """Every file beside and inside the dataset (a journal would sit beside it)."""
    return {p.relative_to(folder): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("robot_type", ["so100_follower", "so101_follower"])
@pytest.mark.parametrize(
    ("gripper_pos", "state"),
    [
        (70.0, GripperState.OPEN),
        (30.0, GripperState.OPEN),
        (20.0, GripperState.PARTIALLY_CLOSED),
        (6.0, GripperState.CLOSED),
    ],
)
def test_so_follower_gripper_is_read_in_percent_from_its_last_entry(robot_type, gripper_pos, state):
    assert PROFILES[robot_type].gripper_state([12.0, -40.0, 60.0, 45.0, 3.0, gripper_pos]) is state


def test_a_robot_without_a_profile_is_refused_naming_robot_type_and_the_flags(tmp_path):
    root = build_so101_dataset(tmp_path / "koch", episodes=1, frames=16, robot_type="koch_follower")
    before = snapshot(tmp_path)
    result = annotate(root)
    assert result.returncode != 0
    assert "robot_type 'koch_follower' has no robot profile" in result.stderr
    assert "--robot-type" in result.stderr and "--gripper-index --gripper-open-at --gripper-closed-at" in result.stderr
    assert snapshot(tmp_path) == before


def test_the_gripper_flags_describe_a_robot_without_a_profile(tmp_path):
    root = build_so101_dataset(tmp_path / "koch", episodes=1, frames=16, robot_type="koch_follower")
    result = annotate(root, "--gripper-index=5", "--gripper-open-at=30", "--gripper-closed-at=10")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "annotated 1 episodes" in result.stdout


@pytest.mark.parametrize(
    ("build", "flags", "message"),
    [
        (
            {},
            ["--gripper-index=6"],
            r"gripper index [6] of robot profile 'so101_follower' is out of range: observation.state has 6 entries",
        ),
        (
            {},
            ["--gripper-open-at=10", "--gripper-closed-at=80"],
            "robot profile 'so101_follower': open_at (10.0 percent of the calibrated range) must lie above "
            "closed_at (80.0); the thresholds are inverted",
        ),
        (
            {},
            ["--third-person-camera=observation.images.top"],
            "--third-person-camera 'observation.images.top' is not a camera of the dataset (cameras: "
            "['observation.images.front', 'observation.images.wrist'])",
        ),
        (
            {"action_names": [f"ee.{axis}" for axis in ("x", "y", "z", "wx", "wy", "gripper_pos")]},
            [],
            "action.names: robot profile 'so101_follower' expects ['shoulder_pan.pos', 'shoulder_lift.pos', "
            "'elbow_flex.pos', 'wrist_flex.pos', 'wrist_roll.pos', 'gripper.pos'], found ['ee.x'",
        ),
        (
            {"tasks": [SO101_TASKS[0], "wave at the camera"], "episodes": 2},
            [],
            "it cannot parse episode(s) [1]: 'wave at the camera'",
        ),
    ],
    ids=["gripper_index_out_of_range", "inverted_thresholds", "missing_camera", "action_names", "unparsed_instruction"],
)
def test_bad_input_is_refused_naming_the_field_and_nothing_is_written(tmp_path, build, flags, message):
    root = build_so101_dataset(tmp_path / "so101", **{"episodes": 1, "frames": 16, **build})
    before = snapshot(tmp_path)
    result = annotate(root, *flags)
    assert result.returncode != 0
    assert message in result.stderr, result.stderr[-2000:]
    assert "Traceback" not in result.stderr  # one line, not a stack
    assert snapshot(tmp_path) == before


def test_an_unparsed_instruction_points_to_the_http_teacher(tmp_path):
    root = build_so101_dataset(tmp_path / "so101", episodes=1, frames=16, tasks=["fold the towel in half"])
    result = annotate(root)
    assert result.returncode != 0
    assert "episode(s) [0]: 'fold the towel in half'" in result.stderr and "--teacher http" in result.stderr
