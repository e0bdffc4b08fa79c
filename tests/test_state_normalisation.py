"""`state_std_floor`: a state entry the demonstrations barely move is divided by its floor, not its spread,
in training and in a reloaded checkpoint's evaluation alike; an entry without a floor keeps its spread."""

import pytest
import torch
from lerobot.processor import PolicyProcessorPipeline

from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors
from tests.support.batches import env_observation, raw_training_batch, training_batch

STATE = "observation.state"


def state_stats() -> dict:
    # position entries spread 10 cm, orientation 0.003-0.03 rad (a scripted expert's jitter), fingers 2 cm
    std = torch.tensor([0.1, 0.08, 0.09, 0.009, 0.003, 0.03, 0.018, 0.018])
    return {STATE: {"mean": torch.zeros(8), "std": std}, "action": {"min": -torch.ones(7), "max": torch.ones(7)}}


def normalised_state(preprocessor, state: torch.Tensor) -> torch.Tensor:
    observation = env_observation()
    observation[STATE] = state[None].clone()
    return preprocessor(observation)[STATE].reshape(-1)


def test_the_floor_bounds_what_a_small_drift_of_a_still_entry_becomes(make_config, tmp_path):
    drift = torch.tensor([0.01, 0.01, 0.01, 0.03, 0.02, 0.05, 0.01, -0.01])  # what closed loop adds to the recording
    plain, _ = make_cotinyvla_pre_post_processors(make_config(), state_stats())
    floor = [0.0, 0.0, 0.0, 0.05, 0.05, 0.05, 0.0, 0.0]  # the orientation's; the fingers keep their 0.018
    floored, _ = make_cotinyvla_pre_post_processors(make_config(state_std_floor=floor), state_stats())
    assert normalised_state(plain, drift)[4].item() > 6  # 0.02 rad over a 0.003 spread: six sigma
    expected = drift / torch.tensor([0.1, 0.08, 0.09, 0.05, 0.05, 0.05, 0.018, 0.018])
    torch.testing.assert_close(normalised_state(floored, drift), expected)

    floored.save_pretrained(tmp_path)
    reloaded = PolicyProcessorPipeline.from_pretrained(tmp_path, config_filename="policy_preprocessor.json")
    torch.testing.assert_close(normalised_state(reloaded, drift), expected)


def test_state_noise_is_drawn_in_the_states_units_in_training_only(make_config, dataset_root):
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy

    meta = LeRobotDatasetMetadata("local/cotinyvla_test", root=dataset_root)
    noise = [0.0, 0.01, 0.0, 0.05, 0.0, 0.0, 0.002, 0.0]
    config = make_config(state_std_floor=[0.02] * 8, state_noise_std=noise, frames_per_view=1)
    policy = CoTinyVLAPolicy(config, dataset_meta=meta)
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, meta.stats)
    raw = raw_training_batch(batch_size=256, frames=1)
    batch = training_batch(preprocessor, raw)
    torch.manual_seed(0)
    inputs, _ = policy.training_streams.build(batch)
    drawn = inputs.state - batch[STATE][:, -1]
    divisor = torch.as_tensor(meta.stats[STATE]["std"]).float().clamp(min=0.02)
    torch.testing.assert_close(drawn.std(0), torch.tensor(noise) / divisor, rtol=0.15, atol=0.0)
    # a policy built for evaluation (no dataset metadata) adds none
    evaluated = CoTinyVLAPolicy(config)
    inputs, _ = evaluated.training_streams.build(batch)
    torch.testing.assert_close(inputs.state, batch[STATE][:, -1])


@pytest.mark.parametrize("field_name", ["state_std_floor", "state_noise_std"])
def test_a_list_of_the_wrong_length_is_named(make_config, field_name):
    with pytest.raises(
        ValueError, match=rf"{field_name}: expected one standard deviation per state entry \(8\), got 3"
    ):
        make_config(**{field_name: [0.1, 0.1, 0.1]}).validate_features()
