"""Exact multi-token continuation of Qwen3.5's hybrid (attention + Gated DeltaNet) cache.

transformers' Gated DeltaNet layer continues its convolution and recurrent states only for one-token
steps: an input of several tokens with a cache restarts both from zero, silently dropping everything
cached before it. Appending a frame pair, a template phrase or the closing tokens to a cached stream
needs the continuation for any length. The convolution continues from its last `kernel` inputs (the
update rule already handles any length) and the delta rule starts from the cached recurrent state;
the attention layers' KV cache already continues exactly.

Without the optional fla kernels, a continuation of up to `SINGLE_CHUNK_MAX_TOKENS` tokens takes the
delta rule as one chunk solved by a triangular solve (`single_chunk_gated_delta_rule`): transformers'
torch chunk rule pads to 64-token chunks and inverts each chunk's matrix row by row in a Python loop,
and its recurrent rule loops over tokens. Longer continuations take transformers' chunk rule.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn
from transformers.cache_utils import Cache
from transformers.models.qwen3_5.modeling_qwen3_5 import (
    Qwen3_5GatedDeltaNet,
    apply_mask_to_padding_states,
    l2norm,
    torch_chunk_gated_delta_rule,
)

# Up to this length one triangular solve beats transformers' torch rules on the CPU: 1.3x at 125 tokens
# (a frame pair with its markers), 2-4x at 5-64, about even at 200 (`benchmarks/kernels_cpu.py`).
SINGLE_CHUNK_MAX_TOKENS = 160


def single_chunk_gated_delta_rule(
    query: torch.Tensor,
    key: torch.Tensor,
    value: torch.Tensor,
    g: torch.Tensor,
    beta: torch.Tensor,
    initial_state: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The gated delta rule over L tokens from ``initial_state``, as one chunk: outputs and final state.

    Inputs are (B, L, H, D) for query/key/value and (B, L, H) for g (log decay) and beta, as in
    transformers' rules (query and key are L2-normalised here). Within the chunk the delta rule's
    corrections form the unit lower-triangular system (I + tril(diag(beta) K K^T * decay, -1)), solved
    once instead of row by row.
    """
    dtype = query.dtype
    query, key = l2norm(query.float()), l2norm(key.float())
    query, key, value, g, beta = (x.transpose(1, 2).float() for x in (query, key, value, g, beta))
    query = query * query.shape[-1] ** -0.5
    decay = g.cumsum(-1)  # (B, H, L): log decay from the chunk start to each token
    pair_decay = (decay.unsqueeze(-1) - decay.unsqueeze(-2)).tril().exp().tril()  # token j -> token i >= j
    k_beta = key * beta.unsqueeze(-1)
    eye = torch.eye(key.shape[-2], dtype=key.dtype, device=key.device)
    system = eye + (k_beta @ key.transpose(-1, -2) * pair_decay).tril(-1)
    solve = torch.linalg.solve_triangular(system, eye.expand_as(system), upper=False, unitriangular=True)
    state = initial_state.float()
    from_start = decay.exp().unsqueeze(-1)  # decay of the initial state up to each token
    new_values = solve @ (value * beta.unsqueeze(-1)) - solve @ (k_beta * from_start) @ state
    out = (query * from_start) @ state + (query @ key.transpose(-1, -2) * pair_decay) @ new_values
    total = decay[..., -1:]
    key_to_end = key * (total - decay).exp().unsqueeze(-1)
    state = state * total.exp().unsqueeze(-1) + key_to_end.transpose(-1, -2) @ new_values
    return out.transpose(1, 2).to(dtype), state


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
        if self.chunk_gated_delta_rule is torch_chunk_gated_delta_rule and seq_len <= SINGLE_CHUNK_MAX_TOKENS:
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
    """Give every Gated DeltaNet layer of ``backbone`` the continuing forward (same weights, same names)."""
    for module in backbone.modules():
        if type(module) is Qwen3_5GatedDeltaNet:
            module.__class__ = ContinuingGatedDeltaNet
