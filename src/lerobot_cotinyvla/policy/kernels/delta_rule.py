"""The gated delta rule of Qwen3.5's Gated DeltaNet layers by triangular solves, for the CPU.

Where the fla kernels are absent, transformers falls back to `torch_chunk_gated_delta_rule`: per
64-token chunk it inverts the unit lower-triangular matrix of the delta rule's corrections row by row,
in a Python loop of in-place slice writes. In training each write is a `CopySlices` node whose
backward fills and copies the whole matrix: on 2 CPU cores that loop was about 70% of the tiny
model's training step (torch profiler: `fill_` and `copy_`). Here each chunk's system is solved by
one `torch.linalg.solve_triangular`, whose backward is one more solve; the arithmetic is otherwise
transformers' (float32, L2-normalised query and key, 64-token chunks, the state carried over).
"""

from __future__ import annotations

import torch
from transformers.models.qwen3_5.modeling_qwen3_5 import l2norm

CHUNK_TOKENS = 64  # transformers' chunk length


def single_chunk_gated_delta_rule(
    query: torch.Tensor,
    key: torch.Tensor,
    value: torch.Tensor,
    g: torch.Tensor,
    beta: torch.Tensor,
    initial_state: torch.Tensor,
    l2_normalise: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The gated delta rule over L tokens from ``initial_state``, as one chunk: outputs and final state.

    Inputs are (B, L, H, D) for query/key/value and (B, L, H) for g (log decay) and beta, as in
    transformers' rules (query and key are L2-normalised here unless ``l2_normalise`` is off). Within
    the chunk the delta rule's corrections form the unit lower-triangular system
    (I + tril(diag(beta) K K^T * decay, -1)), solved once instead of row by row.
    """
    dtype = query.dtype
    if l2_normalise:
        query, key = l2norm(query.float()), l2norm(key.float())
    query, key, value, g, beta = (x.transpose(1, 2).float() for x in (query, key, value, g, beta))
    query = query * query.shape[-1] ** -0.5
    decay = g.cumsum(-1)  # (B, H, L): log decay from the chunk start to each token
    pair_decay = (decay.unsqueeze(-1) - decay.unsqueeze(-2)).tril().exp().tril()  # token j -> token i >= j
    k_beta = key * beta.unsqueeze(-1)
    eye = torch.eye(key.shape[-2], dtype=key.dtype, device=key.device)
    system = eye + (k_beta @ key.transpose(-1, -2) * pair_decay).tril(-1)
    state = initial_state.float()
    from_start = decay.exp().unsqueeze(-1)  # decay of the initial state up to each token
    # One solve for both right-hand sides (the beta-scaled values and the decayed keys the state meets).
    rhs = torch.cat([value * beta.unsqueeze(-1), k_beta * from_start], dim=-1)
    solved = torch.linalg.solve_triangular(system, rhs, upper=False, unitriangular=True)
    solved_values, solved_keys = solved.split([value.shape[-1], key.shape[-1]], dim=-1)
    new_values = solved_values - solved_keys @ state
    out = (query * from_start) @ state + (query @ key.transpose(-1, -2) * pair_decay) @ new_values
    total = decay[..., -1:]
    key_to_end = key * (total - decay).exp().unsqueeze(-1)
    state = state * total.exp().unsqueeze(-1) + key_to_end.transpose(-1, -2) @ new_values
    return out.transpose(1, 2).to(dtype), state


def chunked_gated_delta_rule(
    query: torch.Tensor,
    key: torch.Tensor,
    value: torch.Tensor,
    g: torch.Tensor,
    beta: torch.Tensor,
    chunk_size: int = CHUNK_TOKENS,
    initial_state: torch.Tensor | None = None,
    output_final_state: bool = False,
    use_qk_l2norm_in_kernel: bool = False,
) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Drop-in for transformers' `torch_chunk_gated_delta_rule` (same arguments and results): the
    sequence in ``chunk_size``-token chunks, each by `single_chunk_gated_delta_rule` from the state the
    previous one left."""
    batch, length, heads, key_dim = key.shape
    if initial_state is None:
        initial_state = torch.zeros(batch, heads, key_dim, value.shape[-1], device=key.device)
    if use_qk_l2norm_in_kernel:
        query, key = l2norm(query.float()), l2norm(key.float())
    state, outputs = initial_state, []
    for start in range(0, length, chunk_size):
        window = slice(start, start + chunk_size)
        out, state = single_chunk_gated_delta_rule(
            query[:, window], key[:, window], value[:, window], g[:, window], beta[:, window], state, l2_normalise=False
        )
        outputs.append(out)
    return torch.cat(outputs, dim=1).to(value.dtype), state if output_final_state else None
