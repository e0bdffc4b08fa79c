"""Small LeRobotDataset v3 files built by the tests: LIBERO-shaped (two cameras, 8-dim state, CoT columns)
and SO-101-shaped (what `lerobot-record` writes for an SO-101 follower arm)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_cotinyvla.data.cot_columns import episode_rows, write_cot_columns
from lerobot_cotinyvla.reasoning import GripperState
from tests.support.batches import THIRD, WRIST
from tests.support.cot_labels import PLAN, think_text
from tests.support.robot_plugins.lerobot_robot_kinematic_so101 import SO101_MOTORS

TASKS = ["pick up the black bowl next to the ramekin and place it on the plate", "put the bowl on the stove"]


def libero_like_features(image_size: int, cameras: tuple[str, ...]) -> dict:
    features = {
        key: {"dtype": "image", "shape": (image_size, image_size, 3), "names": ["height", "width", "channel"]}
        for key in cameras
    }
    features["observation.state"] = {"dtype": "float32", "shape": (8,), "names": [f"s{i}" for i in range(8)]}
    features["action"] = {"dtype": "float32", "shape": (7,), "names": [f"a{i}" for i in range(7)]}
    return features


def build_dataset(
    root: Path,
    *,
    episodes: int = 2,
    frames: int = 16,
    image_size: int = 64,
    fps: int = 20,
    cameras: tuple[str, ...] = (THIRD, WRIST),
    with_cot: bool = True,
    seed: int = 0,
) -> Path:
    rng = np.random.default_rng(seed)
    dataset = LeRobotDataset.create(
        repo_id="local/cotinyvla_test",
        fps=fps,
        features=libero_like_features(image_size, cameras),
        root=root,
        robot_type="libero_panda",
        use_videos=False,
    )
    for episode in range(episodes):
        for _ in range(frames):
            item = {key: rng.integers(0, 255, (image_size, image_size, 3), dtype=np.uint8) for key in cameras}
            state = rng.normal(size=8).astype(np.float32)
            state[6], state[7] = 0.04, -0.04
            item["observation.state"] = state
            item["action"] = rng.uniform(-1, 1, size=7).astype(np.float32)
            item["task"] = TASKS[episode % len(TASKS)]
            dataset.add_frame(item)
        dataset.save_episode()
    dataset.finalize()
    if with_cot:
        rows = {
            episode: episode_rows(
                PLAN,
                [(0.0, think_text(1, GripperState.OPEN)), (frames / fps / 2, think_text(3, GripperState.CLOSED))],
                [f"could you {TASKS[episode % len(TASKS)]}", f"please {TASKS[episode % len(TASKS)]}"],
            )
            for episode in range(episodes)
        }
        write_cot_columns(root, rows)
    return root


# `lerobot-record` with an SO-101 follower: one `<motor>.pos` entry per motor, in LeRobot's motor order.
SO101_JOINT_NAMES = [f"{motor}.pos" for motor in SO101_MOTORS]
SO101_TASKS = ["grab the pink lego brick and put it in the box", "Pick up the red cube and place it on the plate."]
SO101_CAMERAS = ("observation.images.front", "observation.images.wrist")
SO101_GRIPPER_OPEN, SO101_GRIPPER_HOLDING = 70.0, 6.0  # gripper.pos, 0 (jaws touching) to 100 (fully open)


def so101_features(image_size: int, cameras: tuple[str, ...], action_names: list[str]) -> dict:
    features = {
        key: {"dtype": "video", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]}
        for key in cameras
    }
    features["observation.state"] = {"dtype": "float32", "shape": (6,), "names": list(SO101_JOINT_NAMES)}
    features["action"] = {"dtype": "float32", "shape": (6,), "names": list(action_names)}
    return features


def so101_pick_and_place(frames: int, rng: np.random.Generator) -> np.ndarray:
    """Joint positions (degrees) and gripper.pos of one pick-and-place: open on the way to the object,
    closed on it for the carry (the torque-limited jaws stall at the object's width), open to let go."""
    progress = np.linspace(0.0, 1.0, frames)
    joints = np.stack(
        [
            -30 + 60 * progress,  # shoulder_pan: from the object to the box
            -60 + 25 * np.sin(np.pi * progress),  # shoulder_lift: down, up over the carry, down
            70 - 20 * np.sin(np.pi * progress),
            40 + 10 * np.sin(2 * np.pi * progress),
            np.full(frames, 5.0),
        ],
        axis=1,
    ) + rng.normal(scale=0.3, size=(frames, 5))
    close_at, open_at = int(0.3 * frames), int(0.75 * frames)
    gripper = np.full(frames, SO101_GRIPPER_OPEN)
    gripper[close_at:open_at] = SO101_GRIPPER_HOLDING
    ramp = min(3, close_at)  # a few frames of travel between the two
    gripper[close_at - ramp : close_at] = np.linspace(SO101_GRIPPER_OPEN, SO101_GRIPPER_HOLDING, ramp + 2)[1:-1]
    return np.concatenate([joints, gripper[:, None]], axis=1).astype(np.float32)


def build_so101_dataset(
    root: Path,
    *,
    episodes: int = 3,
    frames: int = 60,
    image_size: int = 64,
    tasks: list[str] = SO101_TASKS,
    robot_type: str | None = "so101_follower",
    cameras: tuple[str, ...] = SO101_CAMERAS,
    action_names: list[str] = SO101_JOINT_NAMES,
    seed: int = 0,
) -> Path:
    """An SO-101-shaped LeRobotDataset v3 as `lerobot-record` leaves it: 30 fps video of the `front` and
    `wrist` cameras, 6 joint positions in degrees with the gripper as 0-100, the action the next
    position target, `robot_type` in `meta/info.json`, free-text pick-and-place task strings."""
    rng = np.random.default_rng(seed)
    dataset = LeRobotDataset.create(
        repo_id="local/so101_test",
        fps=30,
        features=so101_features(image_size, cameras, action_names),
        root=root,
        robot_type=robot_type,
        use_videos=True,
    )
    for episode in range(episodes):
        states = so101_pick_and_place(frames, rng)
        for frame, state in enumerate(states):
            item = {key: rng.integers(0, 255, (image_size, image_size, 3), dtype=np.uint8) for key in cameras}
            item["observation.state"] = state
            item["action"] = states[min(frame + 1, frames - 1)]
            item["task"] = tasks[episode % len(tasks)]
            dataset.add_frame(item)
        dataset.save_episode()
    dataset.finalize()
    return root
