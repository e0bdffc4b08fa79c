"""Exact multi-token continuation of Qwen3.5's hybrid (attention + Gated DeltaNet) cache.

transformers' Gated DeltaNet layer continues its convolution and recurrent states only for one-token
steps: an input of several tokens with a cache restarts both from zero, silently dropping everything
cached before it. Appending a frame pair, a template phrase or the closing tokens to a cached stream
needs the continuation for any length. The convolution continues from its last `kernel` inputs (the
update rule already handles any length) and the delta rule starts from the cached recurrent state;
the attention layers' KV cache already continues exactly.

Without the optional fla kernels, every multi-token call takes the delta rule of `delta_rule.py`
(triangular solves instead of transformers' row-by-row Python loop; training too), and a
continuation of up to `SINGLE_CHUNK_MAX_TOKENS` tokens takes it as one chunk.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from transformers.cache_utils import Cache
from transformers.models.qwen3_5.modeling_qwen3_5 import (
    Qwen3_5GatedDeltaNet,
    apply_mask_to_padding_states,
    torch_chunk_gated_delta_rule,
)

from lerobot_cotinyvla.policy.kernels.delta_rule import chunked_gated_delta_rule, single_chunk_gated_delta_rule

# Up to this length one triangular solve beats transformers' torch rules on the CPU: 1.3x at 125 tokens
# (a frame pair with its markers), 2-4x at 5-64, about even at 200 (`benchmarks/kernels_cpu.py`).
SINGLE_CHUNK_MAX_TOKENS = 160


class ContinuingGatedDeltaNet(Qwen3_5GatedDeltaNet):
    """Qwen3.5's Gated DeltaNet layer whose multi-token calls continue the cached state."""

    def forward(
        self,
        hidden_states: torch.Tensor,
        cache_params: Cache | None = None,
        attention_mask: torch.Tensor | None = None,
    ) -> torch.Tensor:
        batch_size, seq_len, _ = hidden_states.shape
        if cache_params is None or seq_len == 1 or not cache_params.has_previous_state(self.layer_idx):
            return super().forward(hidden_states, cache_params, attention_mask)
        hidden_states = apply_mask_to_padding_states(hidden_states, attention_mask)
        layer_cache = cache_params.layers[self.layer_idx]
        mixed_qkv = self.causal_conv1d_update(  # updates the cached conv state in place
            self.in_proj_qkv(hidden_states).transpose(1, 2),
            layer_cache.conv_states,
            self.conv1d.weight.squeeze(1),
            self.conv1d.bias,
            self.activation,
        ).transpose(1, 2)
        query, key, value = torch.split(mixed_qkv, [self.key_dim, self.key_dim, self.value_dim], dim=-1)
        query = query.reshape(batch_size, seq_len, -1, self.head_k_dim)
        key = key.reshape(batch_size, seq_len, -1, self.head_k_dim)
        value = value.reshape(batch_size, seq_len, -1, self.head_v_dim)
        beta = self.in_proj_b(hidden_states).sigmoid()
        g = -self.A_log.float().exp() * F.softplus(self.in_proj_a(hidden_states).float() + self.dt_bias)
        if self.num_v_heads // self.num_k_heads > 1:
            query = query.repeat_interleave(self.num_v_heads // self.num_k_heads, dim=2)
            key = key.repeat_interleave(self.num_v_heads // self.num_k_heads, dim=2)
        if self.chunk_gated_delta_rule is chunked_gated_delta_rule and seq_len <= SINGLE_CHUNK_MAX_TOKENS:
            core_attn_out, recurrent_state = single_chunk_gated_delta_rule(
                query, key, value, g, beta, layer_cache.recurrent_states
            )
        else:
            core_attn_out, recurrent_state = self.chunk_gated_delta_rule(
                query,
                key,
                value,
                g=g,
                beta=beta,
                initial_state=layer_cache.recurrent_states,
                output_final_state=True,
                use_qk_l2norm_in_kernel=True,
            )
        cache_params.update_recurrent_state(recurrent_state, self.layer_idx)
        z = self.in_proj_z(hidden_states).reshape(-1, self.head_v_dim)
        core_attn_out = self.norm(core_attn_out.reshape(-1, self.head_v_dim), z)
        return self.out_proj(core_attn_out.reshape(batch_size, seq_len, -1))


def enable_multi_token_continuation(backbone: nn.Module) -> None:
    """Give every Gated DeltaNet layer of ``backbone`` the continuing forward (same weights, same names)
    and, where transformers fell back to its torch chunk rule (no fla kernels), our chunked rule."""
    for module in backbone.modules():
        if type(module) is Qwen3_5GatedDeltaNet:
            module.__class__ = ContinuingGatedDeltaNet
            if module.chunk_gated_delta_rule is torch_chunk_gated_delta_rule:
                module.chunk_gated_delta_rule = chunked_gated_delta_rule
