"""Robot profiles: the gripper read from the state by robot_type, and `cotinyvla annotate` refusing what a
profile cannot read, naming the field and what it found, with nothing written into the dataset."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from lerobot.motors import MotorNormMode
from lerobot.robots.lekiwi import LeKiwi, LeKiwiClient, LeKiwiClientConfig, LeKiwiConfig
from lerobot.robots.lekiwi import lekiwi as lekiwi_module
from lerobot.robots.so_follower import SO101Follower, SO101FollowerConfig
from lerobot.robots.so_follower import so_follower as so_follower_module
from lerobot.utils.feature_utils import hw_to_dataset_features

from lerobot_cotinyvla.reasoning import GripperState
from lerobot_cotinyvla.robot_profiles import PROFILES, profile_for_dataset
from tests.support.tiny_datasets import SO101_TASKS, build_so101_dataset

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


BASE_VELOCITIES = [0.25, 0.0, 90.0]  # LeKiwi's x.vel, y.vel (m/s) and theta.vel (deg/s): a fast turn


@pytest.mark.parametrize(
    ("robot_type", "after_the_arm"),
    [("so100_follower", []), ("so101_follower", []), ("lekiwi_client", BASE_VELOCITIES), ("lekiwi", BASE_VELOCITIES)],
)
@pytest.mark.parametrize(
    ("gripper_pos", "state"),
    [
        (70.0, GripperState.OPEN),
        (30.0, GripperState.OPEN),
        (20.0, GripperState.PARTIALLY_CLOSED),
        (6.0, GripperState.CLOSED),
    ],
)
def test_an_so_arms_gripper_is_read_in_percent_from_the_arms_last_entry(robot_type, after_the_arm, gripper_pos, state):
    info = {"robot_type": robot_type, "features": {"observation.state": {"shape": [6 + len(after_the_arm)]}}}
    arm = [12.0, -40.0, 60.0, 45.0, 3.0, gripper_pos]
    assert profile_for_dataset(info).gripper_state([*arm, *after_the_arm]) is state


class MotorTable:
    """Stands in for LeRobot's SerialMotorsBus, whose serial backend (rustypot) is not installed here: it keeps
    the motor table a robot builds and the arguments its calibration records the motors with."""

    def __init__(self, port, motors, calibration=None):
        self.motors = motors
        self.recorded = []

    def record_calibration(self, mode, full_turn_motors, inverted_motors=(), motors=None) -> dict:
        self.recorded.append((mode, list(full_turn_motors), list(inverted_motors)))
        return {}

    def resolution(self, model: str) -> int:
        return 4096

    def write_calibration(self, calibration) -> None:
        pass


def test_the_lekiwi_profile_is_the_layout_and_gripper_lerobot_records(tmp_path, monkeypatch):
    for module in (lekiwi_module, so_follower_module):
        monkeypatch.setattr(module, "SerialMotorsBus", MotorTable)
    kiwi = LeKiwi(LeKiwiConfig(cameras={}, calibration_dir=tmp_path / "lekiwi"))
    so101 = SO101Follower(SO101FollowerConfig(port="unused", calibration_dir=tmp_path / "so101"))
    features = hw_to_dataset_features(kiwi.observation_features, "observation")
    features |= hw_to_dataset_features(kiwi.action_features, "action")
    # lerobot-record writes robot.robot_type: the client's is its config's type, the robot class's its name.
    for robot_type in (LeKiwiClientConfig(remote_ip="unused").type, kiwi.robot_type):
        profile = profile_for_dataset({"robot_type": robot_type, "features": features})
        assert profile is PROFILES["lekiwi_client"], robot_type
    profile.check_features(features, "a LeKiwi dataset")  # the state's size and the action's names
    state = features["observation.state"]["names"]
    assert list(LeKiwiClient._state_ft.func(None)) == state  # the laptop side records the robot's layout
    assert state[profile.gripper_entries[0]] == "arm_gripper.pos" and len(profile.state_names) == len(state)
    # The arm is the SO-101 follower's: the same motors, normalised and calibrated the same way, so its gripper
    # reads 0-100 as an SO-101's does and takes the SO thresholds.
    arm = {name.removeprefix("arm_"): m for name, m in kiwi.bus.motors.items() if name.startswith("arm_")}
    assert {n: (m.id, m.model, m.norm_mode) for n, m in arm.items()} == {
        n: (m.id, m.model, m.norm_mode) for n, m in so101.bus.motors.items()
    }
    assert arm["gripper"].norm_mode is MotorNormMode.RANGE_0_100 and kiwi.config.use_degrees
    kiwi.calibrate()
    so101.calibrate()
    kiwi_recorded = [
        (mode, [m.removeprefix("arm_") for m in full], inverted) for mode, full, inverted in kiwi.bus.recorded
    ]
    assert kiwi_recorded == so101.bus.recorded == [("position", ["wrist_roll"], [])]
    so = PROFILES["so101_follower"]
    assert (profile.gripper_units, profile.open_at, profile.closed_at) == (so.gripper_units, so.open_at, so.closed_at)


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
