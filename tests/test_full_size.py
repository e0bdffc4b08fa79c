"""The full-size Qwen3.5-0.8B architecture, built on the meta device (no weights, no memory)."""

import pytest
import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig
from lerobot_cotinyvla.policy.vla_model import CoTinyVLAModel
from tests.support.batches import policy_features


def test_full_size_architecture_has_the_papers_parameter_count(tiny_backbone):
    config = CoTinyVLAConfig(
        backbone=str(tiny_backbone),
        backbone_architecture="qwen3.5-0.8b",
        device="cpu",
        input_features=policy_features(),
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
    )
    with torch.device("meta"):
        model = CoTinyVLAModel(config)
    text = model.backbone.config.text_config
    assert (text.hidden_size, text.num_hidden_layers, text.vocab_size) == (1024, 24, 248320)
    assert text.layer_types[:4] == ["linear_attention"] * 3 + ["full_attention"]
    assert model.backbone.config.vision_config.out_hidden_size == 1024
    total = sum(p.numel() for p in model.parameters())
    proprio = sum(p.numel() for p in model.proprio_projector.parameters())
    assert 0.85e9 < total < 0.95e9, total
    assert 0.9e6 < proprio < 1.2e6, proprio


def test_training_presets_count_what_each_preset_trains(tiny_backbone):
    from lerobot_cotinyvla.bench.training_presets import parameter_counts, persistent_state_gib

    counts = parameter_counts(str(tiny_backbone))
    full, frozen, lora = counts["full"], counts["frozen vision"], counts["LoRA r=16"]
    assert full["trainable"] == full["total"] == frozen["total"]
    assert 0.09e9 < full["total"] - frozen["trainable"] < 0.11e9  # Qwen3.5-0.8B's ~100M-parameter vision encoder
    # What LoRA trains is exactly what it adds (adapters, and PEFT's trained copies of the heads): the base is frozen.
    assert lora["trainable"] == lora["total"] - full["total"]
    assert 0.005 * full["total"] < lora["trainable"] < 0.02 * full["total"]
    assert persistent_state_gib(**full) == pytest.approx(16 * full["total"] / 2**30)
