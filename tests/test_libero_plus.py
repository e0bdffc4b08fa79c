"""LIBERO-Plus: the task metadata, shard configs for lerobot-eval, the merge of shards and the per-axis report.

The metadata is LIBERO-Plus's own `task_classification.json` (``../shared/reference/libero-plus``); shard outputs
are `eval_info.json` files in lerobot-eval's format with successes chosen in the test.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from lerobot.envs.configs import LiberoPlusEnvConfig

from lerobot_cotinyvla.envs.libero_plus import (
    installed_metadata,
    load_task_metadata,
    merge_shards,
    shard_ranges,
    write_shard_configs,
)
from lerobot_cotinyvla.report.files import LIBERO_PLUS_FILES, report_markdown, write_report
from lerobot_cotinyvla.report.report import build_report
from lerobot_cotinyvla.report.statistics import difference_interval, load_published_results
from tests.support.eval_outputs import write_eval_info

METADATA = Path(__file__).resolve().parents[2] / "shared" / "reference" / "libero-plus" / "task_classification.json"
pytestmark = pytest.mark.skipif(not METADATA.is_file(), reason=f"needs LIBERO-Plus's task metadata at {METADATA}")
SUITE_SIZES = {"libero_spatial": 2402, "libero_object": 2518, "libero_goal": 2591, "libero_10": 2519}


@pytest.fixture(scope="module")
def metadata():
    return load_task_metadata(METADATA)


def test_every_one_of_the_10030_tasks_maps_to_lerobots_task_id_with_its_axis_and_level(metadata):
    assert {suite: len(tasks) for suite, tasks in metadata.items()} == SUITE_SIZES
    raw = json.loads(METADATA.read_text())
    for suite, tasks in metadata.items():
        for task, entry in zip(tasks, raw[suite], strict=True):
            assert task.task_id == entry["id"] - 1 and task.name == entry["name"]
            assert task.level == entry.get("difficulty_level")
    spatial = metadata["libero_spatial"]
    assert sum(t.axis == "camera" for t in spatial) == 376 and sum(t.axis == "robot" for t in spatial) == 350
    assert sum(t.axis == "language" for t in spatial) == 390 and sum(t.axis == "background" for t in spatial) == 258
    assert [sum(t.level == level for t in spatial) for level in range(1, 6)] == [480, 669, 630, 432, 191]
    unlevelled = [t for t in metadata["libero_goal"] if t.level is None]
    assert unlevelled and {t.axis for t in unlevelled} == {"light"}
    assert "_view_" in spatial[next(i for i, t in enumerate(spatial) if t.axis == "camera")].name


def test_metadata_out_of_task_order_is_an_error_naming_the_entry(tmp_path):
    raw = json.loads(METADATA.read_text())
    raw["libero_object"][5]["id"] = 99
    (tmp_path / "bad.json").write_text(json.dumps(raw))
    with pytest.raises(ValueError, match=r"libero_object\[5\]\.id: expected 6"):
        load_task_metadata(tmp_path / "bad.json")


def test_without_installed_libero_plus_the_metadata_must_be_given():
    if installed_metadata() is not None:
        pytest.skip("LIBERO-plus is installed here")
    with pytest.raises(FileNotFoundError, match="--metadata"):
        load_task_metadata()


def test_shards_cover_every_task_once_and_are_lerobot_libero_plus_configs(metadata, tmp_path):
    paths = write_shard_configs("libero_spatial", 7, tmp_path / "shards", metadata)
    covered = []
    for path in paths:
        config = yaml.safe_load(path.read_text())
        env = config["env"]
        assert env.pop("type") == "libero_plus" and config["eval"]["n_episodes"] == 1
        libero_plus = LiberoPlusEnvConfig(**env)
        assert libero_plus.episode_length == 220 and libero_plus.is_libero_plus
        covered += libero_plus.task_ids
    assert covered == list(range(2402))
    sizes = [len(r) for r in shard_ranges(2402, 7)]
    assert max(sizes) - min(sizes) <= 1
    with pytest.raises(FileExistsError, match="shard configs exist"):
        write_shard_configs("libero_spatial", 7, tmp_path / "shards", metadata)


def shard_outputs(tmp_path: Path, metadata, success, ranges) -> list[Path]:
    """lerobot-eval outputs of the shards of libero_spatial, one episode per task."""
    tasks = metadata["libero_spatial"]
    return [
        write_eval_info(tmp_path / f"shard{i}", {("libero_spatial", t): [success(tasks[t])] for t in task_ids})
        for i, task_ids in enumerate(ranges)
    ]


def test_merged_shards_report_success_per_axis_and_level_and_margins_on_the_published_counts(metadata, tmp_path):
    # Camera tasks succeed, plus the robot-initial-state ones at level 1; everything else fails.
    def success(task):
        return task.axis == "camera" or (task.axis == "robot" and task.level == 1)

    shards = shard_outputs(tmp_path, metadata, success, shard_ranges(2402, 3))
    merged = merge_shards(shards, tmp_path / "merged", metadata)
    report = build_report([str(merged.parent)])
    rows = {(r.axis, r.level): r for r in report.axes}
    assert (rows["camera", None].successes, rows["camera", None].episodes, rows["camera", None].rate) == (
        376,
        376,
        100.0,
    )
    robot_level_1 = sum(t.axis == "robot" and t.level == 1 for t in metadata["libero_spatial"])
    assert rows["robot", 1].successes == rows["robot", 1].episodes == robot_level_1
    assert rows["robot", 2].successes == 0 and rows["language", None].rate == 0.0
    total = rows["total", None]
    assert (total.successes, total.episodes) == (376 + robot_level_1, 2402)
    best = next(m for m in report.plus_margins if m.baseline == "OpenVLA-OFT+")
    published = next(m for m in load_published_results()["libero_plus"]["methods"] if m["name"] == "OpenVLA-OFT+")[
        "suites"
    ]["libero_spatial"]
    expected = difference_interval(total.successes, 2402, published["successes"], published["episodes"])
    assert (best.margin, best.low, best.high) == tuple(round(100 * v, 2) for v in expected)
    assert report.margins == []  # not compared with the standard-LIBERO table
    markdown = report_markdown(report)
    assert "## LIBERO-Plus: success per perturbation axis" in markdown and "| OpenVLA-OFT+ |" in markdown
    written = write_report(report, tmp_path / "report")
    assert [p.name for p in written[-2:]] == list(LIBERO_PLUS_FILES) and all(p.stat().st_size > 5000 for p in written)


def test_a_missing_shard_is_an_error_naming_its_task_ids(metadata, tmp_path):
    ranges = shard_ranges(2402, 4)
    shards = shard_outputs(tmp_path, metadata, lambda task: True, ranges)
    with pytest.raises(ValueError, match=f"miss task ids {ranges[2].start}-{ranges[2].stop - 1} "):
        merge_shards([shards[0], shards[1], shards[3]], tmp_path / "merged", metadata)
    assert not (tmp_path / "merged").exists()


def test_a_task_in_two_shards_is_an_error_naming_it_and_both_shards(metadata, tmp_path):
    shards = shard_outputs(tmp_path, metadata, lambda task: True, [range(0, 1300), range(1299, 2402)])
    with pytest.raises(ValueError, match=r"libero_spatial task 1299 is in two shards: .*shard0.* and .*shard1"):
        merge_shards(shards, tmp_path / "merged", metadata)


def test_cli_writes_shard_configs_and_merges(tmp_path):
    cotinyvla = str(Path(sys.executable).with_name("cotinyvla"))
    common = ["--metadata", str(METADATA)]
    result = subprocess.run(
        [cotinyvla, "libero-plus", "shards", "--suite", "libero_10", "--shards", "2", "--out", str(tmp_path), *common],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.count("lerobot-eval --config_path=") == 2
    result = subprocess.run(
        [cotinyvla, "libero-plus", "merge", str(tmp_path / "nowhere"), "--out", str(tmp_path / "m"), *common],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "cotinyvla libero-plus: error:" in result.stderr and "nowhere" in result.stderr


@pytest.mark.skipif(installed_metadata() is None, reason="LIBERO-plus is not installed (it replaces hf-libero)")
def test_lerobot_eval_runs_a_libero_plus_shard(libero_policy, tmp_path):
    *_, checkpoint = libero_policy
    config = write_shard_configs("libero_spatial", 2402, tmp_path / "shards", load_task_metadata())[0]
    result = subprocess.run(
        [
            str(Path(sys.executable).with_name("lerobot-eval")),
            f"--config_path={config}",
            f"--policy.path={checkpoint}",
            "--policy.device=cpu",
            "--env.episode_length=9",
            "--env.observation_height=96",
            "--env.observation_width=96",
            f"--output_dir={tmp_path / 'eval'}",
        ],
        capture_output=True,
        text=True,
        env=dict(os.environ, HF_HUB_OFFLINE="1"),
    )
    assert result.returncode == 0, result.stderr[-3000:]
    assert json.loads((tmp_path / "eval" / "eval_info.json").read_text())["overall"]["n_episodes"] == 1
