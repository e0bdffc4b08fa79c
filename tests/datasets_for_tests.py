"""Small LeRobotDataset v3 files built by the tests (two cameras, 8-dim state, CoT columns)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_cotinyvla.data.cot_columns import episode_rows, write_cot_columns
from lerobot_cotinyvla.reasoning import GripperState, Think

TASKS = ["pick up the black bowl next to the ramekin and place it on the plate", "put the bowl on the stove"]
PLAN = ["reach the bowl", "grasp the bowl", "move above the target", "release the bowl"]


def libero_like_features(image_size: int, cameras: tuple[str, ...]) -> dict:
    features = {
        key: {"dtype": "image", "shape": (image_size, image_size, 3), "names": ["height", "width", "channel"]}
        for key in cameras
    }
    features["observation.state"] = {"dtype": "float32", "shape": (8,), "names": [f"s{i}" for i in range(8)]}
    features["action"] = {"dtype": "float32", "shape": (7,), "names": [f"a{i}" for i in range(7)]}
    return features


def think_for(step: int, gripper: GripperState) -> str:
    return Think(step, PLAN[step - 1], gripper, PLAN[min(step, len(PLAN) - 1)]).format()


def build_dataset(
    root: Path,
    *,
    episodes: int = 2,
    frames: int = 16,
    image_size: int = 64,
    fps: int = 20,
    cameras: tuple[str, ...] = ("observation.images.image", "observation.images.image2"),
    with_cot: bool = True,
    seed: int = 0,
) -> Path:
    rng = np.random.default_rng(seed)
    dataset = LeRobotDataset.create(
        repo_id="local/cotinyvla_test",
        fps=fps,
        features=libero_like_features(image_size, cameras),
        root=root,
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
                [(0.0, think_for(1, GripperState.OPEN)), (frames / fps / 2, think_for(3, GripperState.CLOSED))],
                [f"could you {TASKS[episode % len(TASKS)]}", f"please {TASKS[episode % len(TASKS)]}"],
            )
            for episode in range(episodes)
        }
        write_cot_columns(root, rows)
    return root
