"""Batches the way lerobot-train and lerobot-eval hand them to the policy, and the features they describe."""

from __future__ import annotations

import torch
from lerobot.configs import FeatureType, PolicyFeature

from tests.support.cot_labels import cot_rows

THIRD, WRIST = "observation.images.image", "observation.images.image2"


def policy_features(image_size: int = 64, cameras=(THIRD, WRIST), state_dim: int = 8) -> dict:
    """A policy's `input_features`: the cameras as (3, size, size) frames and the state."""
    features = {key: PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size)) for key in cameras}
    features["observation.state"] = PolicyFeature(FeatureType.STATE, (state_dim,))
    return features


def raw_training_batch(batch_size: int = 2, frames: int = 8, image_size: int = 64, seed: int = 0, **rows) -> dict:
    generator = torch.Generator().manual_seed(seed)
    return {
        THIRD: torch.rand(batch_size, frames, 3, image_size, image_size, generator=generator),
        WRIST: torch.rand(batch_size, frames, 3, image_size, image_size, generator=generator),
        "observation.state": torch.randn(batch_size, frames, 8, generator=generator),
        "action": torch.rand(batch_size, 8, 7, generator=generator) - 0.5,
        "action_is_pad": torch.zeros(batch_size, 8, dtype=torch.bool),
        "task": ["pick up the bowl"] * batch_size,
        "timestamp": torch.full((batch_size,), 0.5),
        "episode_index": torch.zeros(batch_size, dtype=torch.long),
        "language_persistent": [cot_rows(**rows) for _ in range(batch_size)],
    }


def training_batch(preprocessor, raw: dict) -> dict:
    """What lerobot-train hands the policy: the preprocessed batch, each sample's `language_persistent` rows
    kept as LeRobot's collate keeps them (a list per sample)."""
    batch = preprocessor(raw)
    assert batch["language_persistent"] == raw["language_persistent"]
    return batch


def env_observation(image_size: int = 64, seed: int = 0, task: str = "pick up the bowl") -> dict:
    generator = torch.Generator().manual_seed(seed)
    return {
        THIRD: torch.rand(1, 3, image_size, image_size, generator=generator),
        WRIST: torch.rand(1, 3, image_size, image_size, generator=generator),
        "observation.state": torch.randn(1, 8, generator=generator),
        "task": [task],
    }
