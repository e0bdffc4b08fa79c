"""The policy's vision patch embedding (`kernels/patch_embed.py`) against transformers' Conv3d."""

import torch
from transformers.models.qwen3_5.modeling_qwen3_5 import Qwen3_5VisionPatchEmbed

from lerobot_cotinyvla.policy.vla_model import CoTinyVLAModel


def test_the_policys_patch_embedding_computes_transformers_conv3d_and_its_weight_gradients(make_config):
    patch_embed = CoTinyVLAModel(make_config(), master_weights=True).backbone.model.visual.patch_embed
    pixels = torch.randn(24, 3 * 2 * 16 * 16, generator=torch.Generator().manual_seed(0))
    results = []
    for forward in (Qwen3_5VisionPatchEmbed.forward, type(patch_embed).forward):
        patch_embed.zero_grad()
        out = forward(patch_embed, pixels)
        out.square().sum().backward()
        results.append((out, patch_embed.proj.weight.grad.clone(), patch_embed.proj.bias.grad.clone()))
    assert type(patch_embed).forward is not Qwen3_5VisionPatchEmbed.forward
    for ours, theirs in zip(results[1], results[0], strict=True):  # float32 sums in another order
        torch.testing.assert_close(ours, theirs, atol=1e-6 * theirs.abs().max().item(), rtol=1e-4)
