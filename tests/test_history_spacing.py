"""Training and evaluation see the same history: frames `frame_stride` control steps apart.

A dataset row is one control step whatever fps its `meta/info.json` states (the public LIBERO
datasets are labelled 10 fps but hold one row per 20 Hz step); only `dataset_fps` says otherwise.
"""

import pytest
import torch
from lerobot.datasets.factory import resolve_delta_timestamps
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors
from tests.support.batches import env_observation
from tests.support.tiny_datasets import build_dataset

ROWS = 40
DUE_ROW = 30  # late enough that no window offset is clamped at the episode start


def training_window(config, root) -> tuple[list[int], torch.Tensor, torch.Tensor]:
    """Control-step offsets of a training sample's frames, its states, and the rows they should be."""
    dataset = LeRobotDataset("local/cotinyvla_test", root=root)
    windowed = LeRobotDataset(
        "local/cotinyvla_test", root=root, delta_timestamps=resolve_delta_timestamps(config, dataset.meta)
    )
    rows = [DUE_ROW + offset for offset in config.observation_delta_indices]
    expected = torch.stack([dataset[row]["observation.state"] for row in rows])
    offsets = [int(offset * config.control_steps_per_row) for offset in config.observation_delta_indices]
    return offsets, windowed[DUE_ROW]["observation.state"], expected


@pytest.mark.parametrize("label_fps", [10, 20])
@pytest.mark.parametrize("frame_stride", [1, 3])
def test_training_window_covers_the_control_steps_of_the_evaluation_window(
    make_config, tmp_path, label_fps, frame_stride
):
    root = build_dataset(tmp_path / "data", episodes=1, frames=ROWS, fps=label_fps)
    config = make_config(frame_stride=frame_stride)
    policy = CoTinyVLAPolicy(config, dataset_meta=LeRobotDataset("local/cotinyvla_test", root=root).meta)
    offsets, states, expected = training_window(config, root)
    torch.testing.assert_close(states, expected, rtol=0, atol=0)  # the loader returns exactly those rows
    due_step = DUE_ROW
    evaluation = [step - due_step for step in policy.engine.window_steps_of(due_step)]
    assert offsets == evaluation == [-(7 - i) * frame_stride for i in range(8)]


def test_a_truly_subsampled_dataset_says_so_with_dataset_fps(make_config, tmp_path):
    with pytest.raises(ValueError, match=r"dataset_fps: 15 rows per second is not a whole fraction of the 20 Hz"):
        make_config(dataset_fps=15)  # a row would span 4/3 control steps: no chunk can be executed as recorded
    with pytest.raises(ValueError, match=r"frame_stride: 1 control step\(s\) is 0.5 rows.*--policy.frame_stride=2"):
        make_config(dataset_fps=10)
    root = build_dataset(tmp_path / "data", episodes=1, frames=ROWS, fps=10)
    config = make_config(dataset_fps=10, frame_stride=2)
    policy = CoTinyVLAPolicy(config, dataset_meta=LeRobotDataset("local/cotinyvla_test", root=root).meta)
    offsets, states, expected = training_window(config, root)
    assert config.observation_delta_indices == [-7, -6, -5, -4, -3, -2, -1, 0]  # consecutive rows
    torch.testing.assert_close(states, expected, rtol=0, atol=0)
    assert offsets == [step - 40 for step in policy.engine.window_steps_of(40)] == list(range(-14, 1, 2))


def test_a_subsampled_chunk_lasts_as_long_in_execution_as_in_the_recording(make_config, stats, tmp_path):
    """At dataset_fps=10 on a 20 Hz env a training chunk is 8 rows, 16 control steps of the recording; the
    engine holds each row's action for 2 steps, so a chunk is computed every 16 steps, not every 8."""
    root = build_dataset(tmp_path / "data", episodes=1, frames=ROWS, fps=10)
    config = make_config(dataset_fps=10, frame_stride=2, use_plan=False, use_think=False)
    dataset = LeRobotDataset("local/cotinyvla_test", root=root)
    windowed = LeRobotDataset(
        "local/cotinyvla_test", root=root, delta_timestamps=resolve_delta_timestamps(config, dataset.meta)
    )
    rows = [dataset[row]["action"] for row in range(DUE_ROW, DUE_ROW + config.chunk_size)]
    torch.testing.assert_close(windowed[DUE_ROW]["action"], torch.stack(rows), rtol=0, atol=0)

    policy = CoTinyVLAPolicy(config, dataset_meta=dataset.meta).eval()
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, stats)
    chunk = torch.linspace(-0.9, 0.9, config.chunk_size * 7).view(config.chunk_size, 7)
    last = policy.model.action_head[-1]
    with torch.no_grad():  # the head writes this chunk whatever it reads: each row has its own values
        last.weight.zero_()
        last.bias.copy_(chunk.flatten())
        steps = 2 * 2 * config.n_action_steps
        executed = [policy.select_action(preprocessor(env_observation(seed=step)))[0] for step in range(steps)]
    expected = [chunk[(step // 2) % config.n_action_steps] for step in range(steps)]
    torch.testing.assert_close(torch.stack(executed), torch.stack(expected))
    assert [record.step for record in policy.chunk_records[0]] == [0, 16]
