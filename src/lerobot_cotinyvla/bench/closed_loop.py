"""Closed-loop and forward-pass benchmarks (`cotinyvla bench`); results go to `benchmarks/`.

The closed-loop benchmark runs one simulated episode of synthetic observations through our engine
and through the straightforward path the paper describes, on the same model in the same process:
when a chunk is due, that path re-encodes the whole sequence (episode segment with the cached PLAN
text, all frames, proprio) and then decodes every reasoning token one cached step at a time, which is
what greedy `generate` does. Our engine run without the THINK schema must give the same tokens and
actions; with the schema it decodes far fewer steps.
"""

from __future__ import annotations

import copy
import statistics
import time
from contextlib import nullcontext
from dataclasses import asdict, dataclass

import numpy as np
import torch

from lerobot_cotinyvla.bench.straightforward import StraightforwardLoop
from lerobot_cotinyvla.envs.libero import THIRD_PERSON_KEY, WRIST_KEY
from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.policy.inference.engine import ClosedLoopEngine
from lerobot_cotinyvla.policy.inference.records import STAGES
from lerobot_cotinyvla.policy.kernels.prepacked_linear import prepacked_linears, stock_linears
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.processor_cotinyvla import (
    make_cotinyvla_pre_post_processors,
)


@dataclass
class LoopResult:
    name: str
    initial_chunk_s: float
    steady_chunk_median_s: float
    steady_chunk_p95_s: float
    seconds_per_8_steps: float
    forward_passes_per_steady_chunk: float
    think_tokens_per_steady_chunk: float
    peak_memory_gib: float | None  # CUDA only: the most memory allocated during any call


def common_prefix(a: list[int], b: list[int]) -> int:
    length = 0
    for x, y in zip(a, b, strict=False):
        if x != y:
            break
        length += 1
    return length


def loop_result(name: str, seconds: list[float], chunk_steps: int, peak_bytes: int | None) -> LoopResult:
    """Latencies of an episode's calls -> the chunk-due statistics (counts are filled in by the caller)."""
    due = seconds[::chunk_steps]
    steady = due[1:]
    return LoopResult(
        name=name,
        initial_chunk_s=due[0],
        steady_chunk_median_s=statistics.median(steady),
        steady_chunk_p95_s=float(np.percentile(steady, 95, method="nearest")),
        seconds_per_8_steps=sum(seconds[chunk_steps:]) / (len(seconds) - chunk_steps) * 8,
        forward_passes_per_steady_chunk=0.0,
        think_tokens_per_steady_chunk=0.0,
        peak_memory_gib=None if peak_bytes is None else peak_bytes / 2**30,
    )


def synthetic_batches(policy: CoTinyVLAPolicy, steps: int, seed: int = 0) -> list[dict]:
    config = policy.config
    stats = {
        "observation.state": {"mean": torch.zeros(config.state_dim), "std": torch.ones(config.state_dim)},
        "action": {"min": -torch.ones(config.action_dim), "max": torch.ones(config.action_dim)},
    }
    preprocessor, _ = make_cotinyvla_pre_post_processors(config, stats)
    generator = torch.Generator().manual_seed(seed)
    size = config.image_size
    batches = []
    for _ in range(steps):
        observation = {key: torch.rand(1, 3, size, size, generator=generator) for key in config.camera_keys}
        observation["observation.state"] = torch.randn(1, config.state_dim, generator=generator)
        observation["task"] = ["pick up the black bowl next to the ramekin and place it on the plate"]
        batches.append(preprocessor(observation))
    return batches


def speedups(base: LoopResult, results: dict[str, LoopResult]) -> dict[str, dict[str, float]]:
    return {
        name: {
            "steady_chunk_latency_x": base.steady_chunk_median_s / r.steady_chunk_median_s,
            "steady_chunk_p95_x": base.steady_chunk_p95_s / r.steady_chunk_p95_s,
            "initial_chunk_latency_x": base.initial_chunk_s / r.initial_chunk_s,
            "compute_per_8_steps_x": base.seconds_per_8_steps / r.seconds_per_8_steps,
            "forward_passes_fraction": r.forward_passes_per_steady_chunk / base.forward_passes_per_steady_chunk,
        }
        for name, r in results.items()
        if name.startswith("engine")
    }


def closed_loop_benchmark(policy: CoTinyVLAPolicy, chunks: int = 4, compile_backend: str | None = None) -> dict:
    """Our engine (with and without the THINK schema) against the straightforward loop, same run.

    The paths take turns on every environment step, in alternating order, so that a machine's drift
    in speed reaches all of them alike. The straightforward loop runs on stock `nn.Linear` calls, as
    the paper's code does. Where our engine's prepacked CPU kernels are in effect (bfloat16 on the
    CPU) a second straightforward loop runs on those kernels, so that the report also gives the
    ratios at equal kernels.

    With ``compile_backend``, the schema engine also runs with its generation passes compiled
    (`generation_graphs.py`) as "engine_schema_compiled". It is warmed up first on a separate
    episode of two chunks, so that compiling (reported as ``compile_warmup_s``) stays out of the
    measured latencies.
    """
    if chunks < 2:
        raise InputError(
            f"chunks: the steady-state latency needs a chunk after the initial one; got {chunks}, expected >= 2"
        )
    config = policy.config
    steps = chunks * config.n_action_steps
    batches = synthetic_batches(policy, steps + 1)[:steps]
    prepacked = bool(prepacked_linears(policy)) and policy.model.dtype == torch.bfloat16 and config.device == "cpu"
    loops = {"straightforward": StraightforwardLoop(policy)}
    if prepacked:
        loops["straightforward_prepacked"] = StraightforwardLoop(policy)
    engines = {}
    for name, constrained in (("engine", False), ("engine_schema", True)):
        engine_config = copy.copy(config)
        engine_config.constrained_think = constrained
        engines[name] = ClosedLoopEngine(policy.model, engine_config)
    if compile_backend:
        engine_config = copy.copy(config)
        engine_config.compile_generation, engine_config.compile_backend = True, compile_backend
        engines["engine_schema_compiled"] = ClosedLoopEngine(policy.model, engine_config)
    own_engine = policy.engine
    cuda = policy.model.device.type == "cuda"

    def engine_action(engine: ClosedLoopEngine):
        def act(batch: dict) -> torch.Tensor:
            policy.engine = engine  # through the policy's own entry point
            return policy.select_action(batch)[0]

        return act

    paths = {name: loop.select_action for name, loop in loops.items()}
    paths.update({name: engine_action(engine) for name, engine in engines.items()})
    seconds: dict[str, list[float]] = {name: [] for name in paths}
    outputs: dict[str, list[torch.Tensor]] = {name: [] for name in paths}
    peaks: dict[str, int | None] = {name: 0 if cuda else None for name in paths}
    warmup_s, counted = None, compile_counters()
    try:
        with torch.no_grad():
            if compile_backend:
                started = time.perf_counter()
                for batch in batches[: config.n_action_steps + 1]:
                    paths["engine_schema_compiled"](batch)
                engines["engine_schema_compiled"].reset()
                engines["engine_schema_compiled"].finished.clear()
                warmup_s = time.perf_counter() - started
            for step, batch in enumerate(batches):
                order = list(paths) if step % 2 == 0 else list(reversed(paths))  # no path always goes first
                for name in order:
                    act = paths[name]
                    with stock_linears(policy) if name == "straightforward" else nullcontext():
                        if cuda:
                            torch.cuda.synchronize()
                            torch.cuda.reset_peak_memory_stats()
                        started = time.perf_counter()
                        outputs[name].append(act(batch))
                        if cuda:
                            torch.cuda.synchronize()
                            peaks[name] = max(peaks[name], torch.cuda.max_memory_allocated())
                        seconds[name].append(time.perf_counter() - started)
                if step % config.n_action_steps == 0:
                    took = ", ".join(f"{name} {seconds[name][-1]:.2f} s" for name in paths)
                    print(f"chunk {step // config.n_action_steps + 1} when due: {took}", flush=True)
    finally:
        policy.engine = own_engine

    results = {name: loop_result(name, seconds[name], config.n_action_steps, peaks[name]) for name in paths}
    thinks = {name: [r["think_ids"] for r in loop.records] for name, loop in loops.items()}
    for name, loop in loops.items():
        results[name].forward_passes_per_steady_chunk = statistics.mean(r["forward_passes"] for r in loop.records[1:])
        results[name].think_tokens_per_steady_chunk = statistics.mean(len(t or []) for t in thinks[name][1:])
    stages = {}
    for name, engine in engines.items():
        records = engine.episodes[0].chunks
        thinks[name] = [r.think_ids for r in records]
        results[name].forward_passes_per_steady_chunk = statistics.mean(r.forward_passes for r in records[1:])
        results[name].think_tokens_per_steady_chunk = statistics.mean(len(t or []) for t in thinks[name][1:])
        stages[name] = {stage: statistics.median(r.stage_seconds[stage] for r in records[1:]) for stage in STAGES}
        stages[name]["streamed_frames_per_chunk"] = statistics.median(r.streamed_frame_seconds for r in records[1:])

    reference = thinks["straightforward"]
    gaps = (torch.stack(outputs["engine"]) - torch.stack(outputs["straightforward"])).abs().amax(-1)
    report = {
        "results": {name: asdict(r) for name, r in results.items()},
        "speedup_over_straightforward": speedups(results["straightforward"], results),
        "engine_equals_straightforward": {
            "same_think_tokens": thinks["engine"] == reference,
            "think_tokens_before_first_difference": [
                common_prefix(ours or [], ref or []) for ours, ref in zip(thinks["engine"], reference, strict=True)
            ],
            "think_tokens": [len(ref or []) for ref in reference],
            "max_action_difference": float(gaps.max()),
            "first_chunk_max_action_difference": float(gaps[: config.n_action_steps].max()),
        },
        "steady_chunk_stage_seconds": stages,
    }
    if compile_backend:
        compiled = torch.stack(outputs["engine_schema_compiled"]) - torch.stack(outputs["engine_schema"])
        report["compiled_generation"] = {
            "backend": compile_backend,
            "compile_warmup_s": warmup_s,
            "same_think_tokens_as_engine_schema": thinks["engine_schema_compiled"] == thinks["engine_schema"],
            "max_action_difference": float(compiled.abs().max()),
            # Graphs traced, CUDA graph recordings inductor skipped, inputs it had to copy into a graph.
            "counters": {name: count - counted[name] for name, count in compile_counters().items()},
        }
    if prepacked:
        report["speedup_at_equal_kernels"] = speedups(results["straightforward_prepacked"], results)
        report["prepacked_kernels_give_identical_outputs"] = thinks["straightforward_prepacked"] == reference and (
            torch.equal(torch.stack(outputs["straightforward_prepacked"]), torch.stack(outputs["straightforward"]))
        )
    return report


def compile_counters() -> dict[str, int]:
    """torch.compile's running counts that tell whether compiled passes replay as CUDA graphs."""
    from torch._dynamo.utils import counters

    return {
        "graphs": counters["stats"]["unique_graphs"],
        "cudagraph_skips": counters["inductor"]["cudagraph_skips"],
        "cudagraph_recorded_non_static_inputs": counters["inductor"]["cudagraph_recorded_non_static_inputs"],
    }


def bench_policy(model: str, dtype: str, device: str, backbone: str, **overrides) -> CoTinyVLAPolicy:
    """A policy with random weights: the tiny backbone, or the full-size Qwen3.5-0.8B architecture."""
    torch.manual_seed(0)
    return CoTinyVLAPolicy(bench_config(model, dtype, device, backbone, **overrides)).to(device).eval()


def bench_config(model: str, dtype: str, device: str, backbone: str, **overrides):
    """The config of `bench_policy`: 8+8 frames at 224x224, the paper's reasoning lengths."""
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig

    fields = dict(
        backbone=backbone,
        backbone_architecture="qwen3.5-0.8b" if model == "full" else None,
        load_backbone_weights=False,
        dtype=dtype,
        device=device,
        push_to_hub=False,
        input_features={
            THIRD_PERSON_KEY: PolicyFeature(FeatureType.VISUAL, (3, 224, 224)),
            WRIST_KEY: PolicyFeature(FeatureType.VISUAL, (3, 224, 224)),
            "observation.state": PolicyFeature(FeatureType.STATE, (8,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        max_plan_tokens=16,
        max_think_tokens=26,  # the paper's ~26 reasoning tokens per chunk
        max_think_slot_tokens=5,  # random weights run every slot to its cap: about the paper's slot lengths
    )
    fields.update(overrides)
    config = CoTinyVLAConfig(**fields)
    config.validate_features()  # state_dim / action_dim from the features above
    return config
