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
import json
import platform
import statistics
import time
from collections import deque
from contextlib import nullcontext
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

from .inference import STAGES, ClosedLoopEngine, frame_at
from .interventions import stack_frames
from .modeling_cotinyvla import CoTinyVLAPolicy
from .prepacked_linear import prepacked_linears, stock_linears
from .processor_cotinyvla import IMAGE_GRID_THW, PIXEL_VALUES, make_cotinyvla_pre_post_processors
from .vla_model import StreamInputs

# The paper's forward-pass profile: (third-person frames, wrist frames).
INPUT_CONFIGURATIONS = {
    "8+8": ("both", 8),
    "4+4": ("both", 4),
    "8+0": ("third", 8),
    "0+8": ("wrist", 8),
    "1+1": ("both", 1),
}


class StraightforwardLoop:
    """The paper's closed loop: full re-encode when a chunk is due, one decode step per token."""

    def __init__(self, policy: CoTinyVLAPolicy):
        self.model, self.config = policy.model, policy.config
        self.layout = self.model.layout
        self.engine = policy.engine  # used only for its window arithmetic
        self.frames: deque = deque(maxlen=policy.engine.window_steps)
        self.plan_ids: list[int] | None = None
        self.actions: deque = deque()
        self.step = -1
        self.records: list[dict] = []

    def select_action(self, batch: dict) -> torch.Tensor:
        frame = (batch[PIXEL_VALUES][0], batch[IMAGE_GRID_THW][0])
        self.step += 1
        self.frames.extend([frame] * (self.frames.maxlen if not self.frames else 1))
        if not self.actions:
            self.actions.extend(self.chunk(batch["task"][0], batch["observation.state"])[: self.config.n_action_steps])
        return self.actions.popleft()

    def decode(self, ids: list[int], images, state, end_id: int, cap: int) -> tuple[list[int], object, int, int]:
        """Prefill ``ids`` then greedy one token per step: generated ids, cache, next position, passes."""
        inputs = StreamInputs(torch.tensor([ids], device=state.device), None, *images, state)
        positions = self.model.position_ids(inputs)
        hidden, cache = self.model.hidden_states(inputs, position_ids=positions, use_cache=True)
        position, passes, generated = int(positions.max()) + 1, 1, []
        while len(generated) < cap:
            token = int(self.model.reasoning_logits(hidden[:, -1]).argmax(-1))
            if token == end_id:
                break
            generated.append(token)
            hidden, cache, position = self.one_token(token, cache, position)
            passes += 1
        return generated, cache, position, passes

    def one_token(self, token: int, cache, position: int):
        device = self.model.reasoning_embeddings.device
        inputs = StreamInputs(torch.tensor([[token]], device=device), None, None, None, None)
        positions = torch.full((3, 1, 1), position, device=device)
        hidden, cache = self.model.hidden_states(inputs, position_ids=positions, past_key_values=cache, use_cache=True)
        return hidden, cache, position + 1

    def chunk(self, instruction: str, state: torch.Tensor) -> torch.Tensor:
        layout, config = self.layout, self.config
        started = time.perf_counter()
        episode = layout.episode_prefix(instruction).ids
        passes = 0
        if config.use_plan:
            episode = episode + [layout.plan_start_id]
            if self.plan_ids is None:
                self.plan_ids, _, _, passes = self.decode(
                    episode, (None, None), state, layout.plan_end_id, config.max_plan_tokens
                )
            episode = episode + self.plan_ids + [layout.plan_end_id] + layout.newline.ids
        window = [frame_at(self.frames, self.step, step) for step in self.engine.window_steps_of(self.step)]
        images = stack_frames(window)
        ids = episode + layout.frame_segment(len(window), config.view_names).ids + layout.chunk_prefix().ids
        think = None
        if config.use_think:
            think, cache, position, think_passes = self.decode(
                ids + [layout.think_start_id], images, state, layout.think_end_id, config.max_think_tokens
            )
            passes += think_passes
            for token in (layout.think_end_id, layout.query_id):
                hidden, cache, position = self.one_token(token, cache, position)
                passes += 1
        else:
            query = torch.tensor([ids + [layout.query_id]], device=state.device)
            hidden, _ = self.model.hidden_states(StreamInputs(query, None, *images, state))
            passes += 1
        actions = self.model.action_chunk(hidden[:, -1])[0]
        self.records.append({"think_ids": think, "forward_passes": passes, "seconds": time.perf_counter() - started})
        return actions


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


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def loop_result(name: str, seconds: list[float], chunk_steps: int, peak_bytes: int | None) -> LoopResult:
    """Latencies of an episode's calls -> the chunk-due statistics (counts are filled in by the caller)."""
    due = seconds[::chunk_steps]
    steady = due[1:]
    return LoopResult(
        name=name,
        initial_chunk_s=due[0],
        steady_chunk_median_s=statistics.median(steady),
        steady_chunk_p95_s=percentile(steady, 0.95),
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
    cuda = policy.model.reasoning_embeddings.device.type == "cuda"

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


def forward_profile(make_policy, repeats: int = 3) -> list[dict]:
    """One training-stream forward pass per input configuration: tokens, milliseconds, peak memory."""
    rows = []
    for label, (views, frames) in INPUT_CONFIGURATIONS.items():
        policy = make_policy(views=views, frames_per_view=frames)
        batch = synthetic_batches(policy, 1)[0]
        engine, layout = policy.engine, policy.model.layout
        ids = layout.episode_prefix(batch["task"][0]).ids + layout.frame_segment(frames, policy.config.view_names).ids
        ids += layout.chunk_prefix().ids + layout.query().ids
        pixel_values, image_grid_thw = stack_frames([(batch[PIXEL_VALUES][0], batch[IMAGE_GRID_THW][0])] * frames)
        inputs = StreamInputs(
            torch.tensor([ids], device=engine.device),
            None,
            pixel_values.to(engine.device),
            image_grid_thw.to(engine.device),
            batch["observation.state"].to(engine.device),
        )
        timings = []
        with torch.no_grad():
            for _ in range(repeats + 1):
                if engine.device.type == "cuda":
                    torch.cuda.synchronize()
                    torch.cuda.reset_peak_memory_stats()
                started = time.perf_counter()
                policy.model.hidden_states(inputs)
                if engine.device.type == "cuda":
                    torch.cuda.synchronize()
                timings.append(time.perf_counter() - started)
        peak = torch.cuda.max_memory_allocated() / 2**30 if engine.device.type == "cuda" else None
        rows.append(
            {"input": label, "tokens": len(ids), "forward_ms": 1000 * statistics.median(timings[1:]), "peak_gib": peak}
        )
    return rows


def bench_policy(model: str, dtype: str, device: str, backbone: str, **overrides) -> CoTinyVLAPolicy:
    """A policy with random weights: the tiny backbone, or the full-size Qwen3.5-0.8B architecture."""
    from lerobot.configs import FeatureType, PolicyFeature

    from .configuration_cotinyvla import CoTinyVLAConfig

    fields = dict(
        backbone=backbone,
        backbone_architecture="qwen3.5-0.8b" if model == "full" else None,
        load_backbone_weights=False,
        dtype=dtype,
        device=device,
        push_to_hub=False,
        input_features={
            "observation.images.image": PolicyFeature(FeatureType.VISUAL, (3, 224, 224)),
            "observation.images.image2": PolicyFeature(FeatureType.VISUAL, (3, 224, 224)),
            "observation.state": PolicyFeature(FeatureType.STATE, (8,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (7,))},
        max_plan_tokens=16,
        max_think_tokens=26,  # the paper's ~26 reasoning tokens per chunk
        max_think_slot_tokens=5,  # random weights run every slot to its cap: about the paper's slot lengths
    )
    fields.update(overrides)
    torch.manual_seed(0)
    return CoTinyVLAPolicy(CoTinyVLAConfig(**fields)).to(device).eval()


def environment() -> dict:
    return {
        "torch": torch.__version__,
        "device": torch.cuda.get_device_name() if torch.cuda.is_available() else platform.processor() or "cpu",
        "threads": torch.get_num_threads(),
    }


def table(header: list[str], rows: list[list[str]]) -> list[str]:
    return [" | ".join(["", *header, ""]).strip(), "|" + "---|" * len(header)] + [
        " | ".join(["", *row, ""]).strip() for row in rows
    ]


def markdown(report: dict) -> str:
    lines = [f"# Benchmark: {report['model']} ({report['dtype']}, {report['environment']['device']})", ""]
    loop = report.get("closed_loop")
    if loop:
        lines += table(
            ["path", "initial chunk s", "steady chunk median s", "p95 s", "s per 8 steps", "passes / chunk", "THINK"]
            + ["peak GiB"],
            [
                [r["name"]]
                + [f"{r[k]:.3f}" for k in ("initial_chunk_s", "steady_chunk_median_s", "steady_chunk_p95_s")]
                + [f"{r['seconds_per_8_steps']:.3f}", f"{r['forward_passes_per_steady_chunk']:.1f}"]
                + [f"{r['think_tokens_per_steady_chunk']:.1f}"]
                + ["n/a (CPU)" if r["peak_memory_gib"] is None else f"{r['peak_memory_gib']:.2f}"]
                for r in loop["results"].values()
            ],
        )
        for key, baseline in (
            ("speedup_over_straightforward", "straightforward (stock nn.Linear)"),
            ("speedup_at_equal_kernels", "straightforward_prepacked (the engine's kernels)"),
        ):
            if key in loop:
                lines += ["", f"Against {baseline}:", ""] + table(
                    ["path", "steady latency x", "p95 x", "initial x", "compute per 8 steps x", "passes (fraction)"],
                    [
                        [name] + [f"{x[k]:.1f}" for k in list(x)[:4]] + [f"{x['forward_passes_fraction']:.2f}"]
                        for name, x in loop[key].items()
                    ],
                )
        stage_names = list(next(iter(loop["steady_chunk_stage_seconds"].values())))
        lines += [""] + table(
            ["path (steady chunk, median s)", *stage_names],
            [[name] + [f"{x[k]:.3f}" for k in stage_names] for name, x in loop["steady_chunk_stage_seconds"].items()],
        )
        same = loop["engine_equals_straightforward"]
        lines += [
            "",
            f"Engine without the schema vs straightforward: same THINK tokens {same['same_think_tokens']} "
            f"(tokens before the first difference, per chunk: {same['think_tokens_before_first_difference']} of "
            f"{same['think_tokens']}); max action difference {same['max_action_difference']:.2e}, first chunk "
            f"{same['first_chunk_max_action_difference']:.2e}.",
        ]
        if "prepacked_kernels_give_identical_outputs" in loop:
            lines.append(
                "Straightforward on prepacked vs stock kernels: identical THINK tokens and actions "
                f"{loop['prepacked_kernels_give_identical_outputs']}."
            )
        compiled = loop.get("compiled_generation")
        if compiled:
            lines.append(
                f"Compiled generation passes ({compiled['backend']}, warm-up with compilation "
                f"{compiled['compile_warmup_s']:.1f} s) vs engine_schema: same THINK tokens "
                f"{compiled['same_think_tokens_as_engine_schema']}, max action difference "
                f"{compiled['max_action_difference']:.2e}; counters {compiled['counters']}."
            )
    profile = report.get("forward_profile")
    if profile:
        full = profile[0]["forward_ms"]
        rows = [
            [row["input"], str(row["tokens"]), f"{row['forward_ms']:.1f}", f"{row['forward_ms'] / full:.2f}"]
            + ["n/a (CPU)" if row["peak_gib"] is None else f"{row['peak_gib']:.2f}"]
            for row in profile
        ]
        lines += [""] + table(["input (third+wrist)", "tokens", "forward ms", "relative to 8+8", "peak GiB"], rows)
    return "\n".join(lines) + "\n"


def write_report(report: dict, out_dir: Path, name: str) -> tuple[Path, Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path, md_path = out_dir / f"{name}.json", out_dir / f"{name}.md"
    json_path.write_text(json.dumps(report, indent=2) + "\n")
    md_path.write_text(markdown(report))
    return json_path, md_path
