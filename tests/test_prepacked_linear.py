"""Prepacked bfloat16 CPU linears give the same numbers as nn.Linear and follow weight changes."""

import copy

import pytest
import torch
from torch import nn

from lerobot_cotinyvla.policy.inference.episode_state import Stream
from lerobot_cotinyvla.policy.kernels.prepacked_linear import (
    PrepackedLinear,
    enable_prepacked_linears,
    packing_supported,
    prepacked_linears,
    stock_linears,
)
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy

pytestmark = pytest.mark.skipif(not packing_supported(), reason="this CPU's oneDNN has no bfloat16 kernels")


def bf16_linear() -> tuple[nn.Linear, PrepackedLinear]:
    torch.manual_seed(0)
    plain = nn.Linear(64, 96).to(torch.bfloat16)
    packed = nn.Sequential(nn.Linear(64, 96).to(torch.bfloat16))
    packed.load_state_dict(nn.Sequential(plain).state_dict())
    assert enable_prepacked_linears(packed) == 1
    return plain, packed[0]


def test_a_prepacked_linear_equals_nn_linear_and_follows_weight_updates():
    plain, packed = bf16_linear()
    x = torch.randn(3, 5, 64, dtype=torch.bfloat16)
    with torch.no_grad():
        assert torch.equal(packed(x), plain(x))
        first_pack = packed.packed_weight()
        for linear in (plain, packed):
            linear.weight.mul_(-2.0)  # an in-place update, as an optimizer step makes
        assert torch.equal(packed(x), plain(x))
        assert packed.packed_weight() is not first_pack
        copied = copy.deepcopy(packed)  # the opaque packed tensor is left out of copies and pickles
        assert torch.equal(copied(x), plain(x))


def test_training_calls_keep_the_autograd_path():
    _, packed = bf16_linear()
    packed(torch.randn(2, 64, dtype=torch.bfloat16)).sum().backward()
    assert packed.weight.grad is not None and "_packed" not in packed.__dict__


def test_a_bfloat16_policy_decodes_the_same_tokens_with_and_without_prepacking(make_config):
    hidden = {}
    for prepack in (False, True):
        torch.manual_seed(0)
        policy = CoTinyVLAPolicy(make_config(dtype="bfloat16", prepack_cpu_linears=prepack)).eval()
        assert bool(prepacked_linears(policy)) == prepack
        engine, model = policy.engine, policy.model
        with torch.no_grad():
            stream = Stream()
            prefill = engine.extend(stream, model.layout.episode_prefix("put the bowl on the plate").ids)
            token = int(model.reasoning_logits(prefill[:, -1]).argmax())
            hidden[prepack] = torch.cat([prefill, engine.extend(stream, [token])], dim=1)
    assert torch.equal(hidden[True], hidden[False])


def test_stock_linears_switches_prepacking_off_for_a_block_only(make_config):
    policy = CoTinyVLAPolicy(make_config(dtype="bfloat16"))
    count = len(prepacked_linears(policy))
    assert count > 0
    with stock_linears(policy):
        assert not prepacked_linears(policy)
    assert len(prepacked_linears(policy)) == count
