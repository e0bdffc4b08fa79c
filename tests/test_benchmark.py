"""The benchmark's two paths compute the same thing, and its report is written."""

import json

from lerobot_cotinyvla.bench.closed_loop import bench_policy, closed_loop_benchmark
from lerobot_cotinyvla.bench.report import write_report
from lerobot_cotinyvla.policy.kernels.prepacked_linear import packing_supported


def test_engine_and_straightforward_loop_give_identical_outputs(tiny_backbone, tmp_path):
    policy = bench_policy("tiny", "float32", "cpu", str(tiny_backbone), image_size=64)
    loop = closed_loop_benchmark(policy, chunks=2, compile_backend="eager")
    assert loop["engine_equals_straightforward"]["same_think_tokens"]
    assert loop["engine_equals_straightforward"]["max_action_difference"] < 1e-4
    results = loop["results"]
    assert (
        results["straightforward"]["think_tokens_per_steady_chunk"]
        == results["engine"]["think_tokens_per_steady_chunk"]
    )
    assert (
        results["engine_schema"]["forward_passes_per_steady_chunk"]
        < results["engine"]["forward_passes_per_steady_chunk"]
    )
    json_path, md_path = write_report(
        {"model": "tiny", "dtype": "float32", "environment": {"device": "cpu"}, "closed_loop": loop}, tmp_path, "tiny"
    )
    assert json.loads(json_path.read_text())["closed_loop"]["results"].keys() == results.keys()
    assert "| engine_schema |" in md_path.read_text()
    # Compiled generation passes, warmed up on an episode of their own, decode the same THINKs.
    compiled = loop["compiled_generation"]
    assert compiled["same_think_tokens_as_engine_schema"] and compiled["max_action_difference"] < 1e-5
    assert compiled["compile_warmup_s"] > 0 and "engine_schema_compiled" in loop["speedup_over_straightforward"]
    assert compiled["counters"]["graphs"] >= 1 and compiled["counters"]["cudagraph_skips"] == 0
    assert (
        results["engine_schema_compiled"]["forward_passes_per_steady_chunk"]
        == (results["engine_schema"]["forward_passes_per_steady_chunk"])
    )


def test_a_bfloat16_cpu_run_also_reports_ratios_at_equal_kernels(tiny_backbone, tmp_path):
    policy = bench_policy("tiny", "bfloat16", "cpu", str(tiny_backbone), image_size=64)
    loop = closed_loop_benchmark(policy, chunks=2)
    if not packing_supported():  # no prepacked kernels on this CPU: nothing to equalise
        assert set(loop["results"]) == {"straightforward", "engine", "engine_schema"}
        assert "speedup_at_equal_kernels" not in loop
        return
    assert set(loop["results"]) == {"straightforward", "straightforward_prepacked", "engine", "engine_schema"}
    assert set(loop["speedup_at_equal_kernels"]) == {"engine", "engine_schema"}
    # Prepacked kernels are bit-identical to stock ones: both straightforward runs decode the same THINKs.
    assert (
        loop["results"]["straightforward_prepacked"]["think_tokens_per_steady_chunk"]
        == (loop["results"]["straightforward"]["think_tokens_per_steady_chunk"])
    )
    _, md_path = write_report(
        {"model": "tiny", "dtype": "bfloat16", "environment": {"device": "cpu"}, "closed_loop": loop}, tmp_path, "t"
    )
    assert "Against straightforward_prepacked" in md_path.read_text()
