"""Our chunked gated delta rule (triangular solves) against transformers' torch chunk rule."""

import pytest
import torch
from transformers.models.qwen3_5.modeling_qwen3_5 import torch_chunk_gated_delta_rule

from lerobot_cotinyvla.policy.kernels.delta_rule import chunked_gated_delta_rule


def inputs(length: int, with_state: bool):
    generator = torch.Generator().manual_seed(length)
    batch, heads, dim = 2, 4, 16
    query, key, value = (torch.randn(batch, length, heads, dim, generator=generator) for _ in range(3))
    g = -3 * torch.rand(batch, length, heads, generator=generator)  # strong decay within a chunk
    beta = torch.rand(batch, length, heads, generator=generator)
    state = torch.randn(batch, heads, dim, dim, generator=generator) if with_state else None
    return [t.requires_grad_() for t in (query, key, value, g, beta)], state


@pytest.mark.parametrize("length", [1, 63, 64, 65, 200])
@pytest.mark.parametrize("with_state", [False, True])
def test_outputs_final_state_and_gradients_equal_transformers_chunk_rule(length, with_state):
    """Lengths around the 64-token chunk: one token, a partial chunk, exactly one, one over, several."""
    results = []
    for rule in (torch_chunk_gated_delta_rule, chunked_gated_delta_rule):
        tensors, state = inputs(length, with_state)
        out, final_state = rule(
            *tensors[:3],
            g=tensors[3],
            beta=tensors[4],
            initial_state=state,
            output_final_state=True,
            use_qk_l2norm_in_kernel=True,
        )
        (out.square().sum() + final_state.square().sum()).backward()
        results.append((out, final_state, *(t.grad for t in tensors)))
    for ours, theirs in zip(results[1], results[0], strict=True):
        torch.testing.assert_close(ours, theirs, atol=1e-5, rtol=1e-4)


def test_the_policy_backbone_trains_through_the_chunked_rule(make_config):
    from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy

    policy = CoTinyVLAPolicy(make_config())
    layers = [m for m in policy.model.backbone.modules() if hasattr(m, "chunk_gated_delta_rule")]
    assert layers and all(m.chunk_gated_delta_rule is chunked_gated_delta_rule for m in layers)


def test_a_policy_flushes_denormal_floats_on_the_cpu_unless_told_not_to(make_config):
    """The delta rule's triangular solves make float32 values below 1.2e-38; the CPU computes those in slow
    microcode (`benchmarks/denormals_cpu.py`), so a policy sets flush-to-zero when it is built."""
    from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy

    torch.set_flush_denormal(False)  # an earlier test's policy may have set it
    try:
        CoTinyVLAPolicy(make_config(flush_cpu_denormals=False))
        assert (torch.tensor([1e-39]) * 1.0).item() > 0.0
        CoTinyVLAPolicy(make_config())
        assert (torch.tensor([1e-39]) * 1.0).item() == 0.0
    finally:
        torch.set_flush_denormal(False)
