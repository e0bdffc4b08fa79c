"""LeRobot 0.6's dataset reader with LeRobot 0.7's single-column reads (`data/delta_window_reads.py`):
the same delta windows and padding, read without decoding the window's camera frames."""

from __future__ import annotations

import multiprocessing

import numpy as np
import pyarrow.parquet as pq
import pytest
import spawned_reader_probe
import torch
from datasets_for_tests import build_so101_dataset
from lerobot.datasets import io_utils
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_cotinyvla.data import delta_window_reads

CHUNK = [i / 20 for i in range(8)]  # the policy's 8-action chunk at the recording's 20 fps
CAMERAS = ("observation.images.image", "observation.images.image2")


def recorded_column(root, column: str) -> np.ndarray:
    table = pq.read_table(sorted((root / "data").rglob("*.parquet")), columns=[column])
    return np.stack(table.column(column).to_pylist()).astype(np.float32)


@pytest.mark.parametrize("episodes", [None, [1]], ids=["all episodes", "episode 1 alone"])
def test_the_action_window_holds_the_recorded_rows_clipped_to_the_episode(dataset_root, episodes):
    dataset = LeRobotDataset(
        "local/cotinyvla_test", root=dataset_root, episodes=episodes, delta_timestamps={"action": CHUNK}
    )
    actions = recorded_column(dataset_root, "action")
    episode_of = recorded_column(dataset_root, "episode_index").astype(int)
    selected = np.flatnonzero(np.isin(episode_of, episodes if episodes else episode_of))
    for sample in (0, 5, 12, 15, 16, 30, 31):  # the first, middle and last frames of 16-frame episodes
        if sample >= len(selected):
            continue
        index = selected[sample]
        episode_rows = np.flatnonzero(episode_of == episode_of[index])
        rows = np.clip(index + np.arange(8), episode_rows[0], episode_rows[-1])
        item = dataset[sample]
        assert item["index"].item() == index
        torch.testing.assert_close(item["action"], torch.from_numpy(actions[rows]))
        assert item["action_is_pad"].tolist() == [index + i > episode_rows[-1] for i in range(8)]


def test_a_sample_decodes_its_own_frames_only(dataset_root, monkeypatch):
    """LeRobot 0.6 on datasets 4.8 decoded the frames of all 8 window rows as well: 18 for 2 cameras."""
    decoded = []
    decode = io_utils.pil_to_chw_tensor
    monkeypatch.setattr(io_utils, "pil_to_chw_tensor", lambda image: decoded.append(image) or decode(image))
    dataset = LeRobotDataset("local/cotinyvla_test", root=dataset_root, delta_timestamps={"action": CHUNK})
    item = dataset[3]
    assert len(decoded) == len(CAMERAS)
    assert all(item[camera].shape == (3, 64, 64) for camera in CAMERAS)


@pytest.fixture(scope="module")
def video_root(tmp_path_factory):
    return build_so101_dataset(tmp_path_factory.mktemp("video") / "so101", episodes=2, frames=12)


def test_video_frames_are_looked_up_at_the_recorded_timestamps(video_root):
    history = [-2 / 30, -1 / 30, 0.0]
    dataset = LeRobotDataset(
        "local/so101_test", root=video_root, delta_timestamps={"observation.images.front": history}
    )
    timestamps = recorded_column(video_root, "timestamp")
    reader = dataset.reader
    for index in (0, 5, 13):
        rows, _ = reader._get_query_indices(index, int(index >= 12))
        looked_up = reader._get_query_timestamps(float(timestamps[index]), rows)
        assert looked_up["observation.images.front"] == pytest.approx(timestamps[rows["observation.images.front"]])
        assert looked_up["observation.images.wrist"] == [pytest.approx(float(timestamps[index]))]
    assert dataset[13]["observation.images.front"].shape == (3, 3, 64, 64)


def test_the_frame_timestamps_are_read_from_the_timestamp_column_alone(video_root):
    dataset = LeRobotDataset(
        "local/so101_test", root=video_root, delta_timestamps={"observation.images.front": [-1 / 30, 0.0]}
    )
    reader = dataset.reader
    dataset[0]  # loads the hf dataset
    columns_read = []
    transform = reader.hf_dataset._format_kwargs["transform"]
    reader.hf_dataset.set_transform(lambda batch: columns_read.append(sorted(batch)) or transform(batch))
    rows, _ = reader._get_query_indices(5, 0)
    reader._get_query_timestamps(5 / 30, rows)
    assert columns_read == [["timestamp"]]


def test_a_spawned_data_worker_reads_the_same_way(dataset_root):
    """lerobot-train's workers are `spawn`ed: they import only what unpickling the dataset needs."""
    dataset = LeRobotDataset("local/cotinyvla_test", root=dataset_root, delta_timestamps={"action": CHUNK})
    dataset[0]
    with multiprocessing.get_context("spawn").Pool(1) as pool:
        read = pool.apply(spawned_reader_probe.window_read_of, (dataset.reader,))
    assert read == f"{delta_window_reads.__name__} torch.Size([8, 7])"
