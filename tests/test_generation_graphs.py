"""Compiled generation passes on the static workspace compute what the eager engine computes.

The CPU cannot record CUDA graphs; it checks what they need: one graph traced without breaks
(``fullgraph=True``), no recompilation once warm, and a workspace whose tensors never move. The
``eager`` backend traces exactly what inductor would compile, without generating code.
"""

import pytest
import torch
import torch._dynamo

from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors
from tests.support.batches import THIRD, WRIST, env_observation

TASKS = ("pick up the bowl", "put the bowl on the plate")


def build(make_config, stats, **overrides):
    torch.manual_seed(0)
    config = make_config(**overrides)
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, stats)
    return CoTinyVLAPolicy(config).eval(), preprocessor


def two_environments(seed: int) -> dict:
    """One observation of two environments with different tasks."""
    first, second = env_observation(seed=seed, task=TASKS[0]), env_observation(seed=seed + 50, task=TASKS[1])
    batch = {key: torch.cat([first[key], second[key]]) for key in (THIRD, WRIST, "observation.state")}
    batch["task"] = list(TASKS)
    return batch


def run_episode(policy, pre, steps: int = 17) -> torch.Tensor:
    policy.reset()
    return torch.stack([policy.select_action(pre(two_environments(step))) for step in range(steps)])


def reasoning(policy) -> list[tuple]:
    """Per environment of the current episode: its PLAN and the THINK tokens of each chunk."""
    return [(episode[0].plan, [record.think_ids for record in episode]) for episode in policy.chunk_records]


def workspace_addresses(policy) -> list[int]:
    tensors = []
    for layer in policy.engine.graphs.workspace.layers:
        tensors += [getattr(layer, name) for name in ("keys", "values", "cumulative_length") if hasattr(layer, name)]
        for name in ("conv_states", "recurrent_states"):  # one tensor per state index
            tensors += list(getattr(layer, name, {}).values())
    assert tensors and all(isinstance(tensor, torch.Tensor) for tensor in tensors)
    return [tensor.data_ptr() for tensor in tensors]


def test_compiled_generation_equals_the_eager_engine_and_replays_without_recompiling(make_config, stats):
    torch._dynamo.reset()  # compiled frames of other tests' policies count against the recompile limit
    eager, pre = build(make_config, stats)
    compiled, _ = build(make_config, stats, compile_generation=True, compile_backend="eager")
    graphs = compiled.engine.graphs
    graphs.compile(torch.device("cpu"))
    calls = []
    language_model_pass = graphs.language_model_pass
    graphs.language_model_pass = lambda *args: calls.append(args[0].shape[1]) or language_model_pass(*args)

    with torch.no_grad():
        first = run_episode(compiled, pre)  # two environments, three chunks each: compiles
        first_reasoning, addresses = reasoning(compiled), workspace_addresses(compiled)
        with torch._dynamo.config.patch(error_on_recompile=True):
            second = run_episode(compiled, pre)  # another episode on the same graphs
        expected = run_episode(eager, pre)

    assert calls and 1 in calls and max(calls) > 1  # one-token steps and template phrases both compiled
    assert workspace_addresses(compiled) == addresses  # what a CUDA graph replays on
    torch.testing.assert_close(first, expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(second, expected, atol=1e-5, rtol=1e-5)
    assert first_reasoning == reasoning(compiled) == reasoning(eager)
    assert len(reasoning(eager)) == 2 and all(len(thinks) == 3 for _, thinks in reasoning(eager))


def test_a_stream_longer_than_the_static_cache_is_refused(make_config, stats):
    policy, pre = build(make_config, stats, compile_generation=True, compile_backend="eager", static_cache_tokens=16)
    with pytest.raises(ValueError, match=r"static_cache_tokens: the stream needs \d+ tokens.*holds 16"):
        policy.select_action(pre(env_observation()))


def test_an_unknown_compile_backend_is_named(make_config):
    with pytest.raises(ValueError, match=r"compile_backend: expected one of .*'inductor'.*got 'tensorrt-llm'"):
        make_config(compile_generation=True, compile_backend="tensorrt-llm")
