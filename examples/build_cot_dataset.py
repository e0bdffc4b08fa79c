"""Build a LeRobotDataset v3 with CoTinyVLA's CoT columns from your own episodes.

    python examples/build_cot_dataset.py /tmp/my_cot_dataset

Replace `my_episodes()` with your recordings: per episode the instruction, the frames of both
cameras, the 8-dim state and 7-dim action per step, the PLAN's subgoals and the THINKs of some
chunks. The PLAN, THINKs and paraphrases become rows of LeRobot's `language_persistent` column (the
schema is in the README, "Dataset columns"), which `lerobot-train --policy.type=cotinyvla` reads.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_cotinyvla.data.cot_columns import episode_rows, write_cot_columns
from lerobot_cotinyvla.data.paraphrase import paraphrases_for
from lerobot_cotinyvla.envs.libero import LIBERO_FPS
from lerobot_cotinyvla.reasoning import GripperState, Think

FPS = LIBERO_FPS  # your robot's control rate: one row per control step (here LIBERO's)
IMAGE_SIZE = 64
CAMERAS = ("observation.images.image", "observation.images.image2")  # third person, wrist


def my_episodes(count: int) -> list[dict]:
    """Stand-in recordings: a gripper that moves to a bowl, closes and lifts it (random pixels)."""
    rng = np.random.default_rng(0)
    episodes = []
    for _ in range(count):
        steps = 24
        closed = np.arange(steps) >= 12  # the gripper closes half-way through
        finger = np.where(closed, 0.01, 0.04).astype(np.float32)
        episodes.append(
            {
                "instruction": "pick up the black bowl and place it on the plate",
                "frames": {
                    key: rng.integers(0, 255, (steps, IMAGE_SIZE, IMAGE_SIZE, 3), dtype=np.uint8) for key in CAMERAS
                },
                # eef position (3), axis-angle (3), the two finger joints (2): LIBERO's 8-dim state.
                "state": np.column_stack([rng.normal(size=(steps, 6)), finger, -finger]).astype(np.float32),
                "action": np.column_stack([rng.uniform(-1, 1, (steps, 6)), np.where(closed, 1.0, -1.0)]).astype(
                    np.float32
                ),
                "plan": ["reach the bowl", "grasp the bowl", "lift the bowl", "place the bowl on the plate"],
                # (start time in seconds of a labelled chunk, THINK of that chunk)
                "thinks": [
                    (0.0, Think(1, "reach the bowl", GripperState.OPEN, "grasp the bowl")),
                    (12 / FPS, Think(2, "grasp the bowl", GripperState.CLOSED, "lift the bowl")),
                ],
            }
        )
    return episodes


def build(root: Path, episodes: list[dict]) -> Path:
    features = {
        key: {"dtype": "image", "shape": (IMAGE_SIZE, IMAGE_SIZE, 3), "names": ["height", "width", "channel"]}
        for key in CAMERAS
    }
    features["observation.state"] = {"dtype": "float32", "shape": (8,), "names": [f"state_{i}" for i in range(8)]}
    features["action"] = {"dtype": "float32", "shape": (7,), "names": [f"action_{i}" for i in range(7)]}
    dataset = LeRobotDataset.create(
        repo_id="local/my_cot_dataset", fps=FPS, features=features, root=root, use_videos=False
    )
    for episode in episodes:
        for step in range(len(episode["action"])):
            frame = {key: episode["frames"][key][step] for key in CAMERAS}
            frame["observation.state"] = episode["state"][step]
            frame["action"] = episode["action"][step]
            frame["task"] = episode["instruction"]
            dataset.add_frame(frame)
        dataset.save_episode()
    dataset.finalize()

    # The CoT columns are written into the finished dataset's parquet files (atomically).
    rows = {
        index: episode_rows(
            episode["plan"],
            [(start, think.format()) for start, think in episode["thinks"]],
            paraphrases_for(episode["instruction"], seed=42),  # the paper's controlled paraphrases
        )
        for index, episode in enumerate(episodes)
    }
    write_cot_columns(root, rows)
    return root


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path, help="a new folder for the dataset (must not exist)")
    parser.add_argument("--episodes", type=int, default=2)
    args = parser.parse_args()
    root = build(args.root, my_episodes(args.episodes))
    dataset = LeRobotDataset("local/my_cot_dataset", root=root)
    print(f"wrote {root}: {dataset.num_episodes} episodes, {dataset.num_frames} frames; frame 0 carries:")
    for row in dataset[0]["language_persistent"][:3]:
        print(f"  {row['style']:>8}: {row['content']!r}")


if __name__ == "__main__":
    main()
