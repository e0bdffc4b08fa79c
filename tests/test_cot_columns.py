"""CoT and paraphrase columns: written atomically, read back per frame."""

import json

import pyarrow.parquet as pq
import pytest
from datasets_for_tests import PLAN, build_dataset, think_for

from lerobot_cotinyvla.data.annotate import annotate, rule_labeller
from lerobot_cotinyvla.data.cot_columns import CoTLabelIndex, episode_rows, write_cot_columns
from lerobot_cotinyvla.reasoning import GripperState, ReasoningFormatError, parse_plan, parse_think


def snapshot(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_think_label_is_the_latest_at_or_before_the_frame(dataset_root):
    index = CoTLabelIndex.from_dataset(dataset_root)
    early, late = index.labels(0, 0.35), index.labels(0, 0.4)
    assert "step 1" in early.think and "step 3" in late.think
    assert parse_plan(early.plan) == PLAN
    assert len(early.paraphrases) == 2


def test_labels_reach_lerobot_dataset_items(dataset_root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    item = LeRobotDataset("local/cotinyvla_test", root=dataset_root)[3]
    assert {row["style"] for row in item["language_persistent"]} == {"plan", "subtask", "task_aug"}


def test_a_failed_write_leaves_the_dataset_as_it_was(tmp_path):
    root = build_dataset(tmp_path / "ds", episodes=1, frames=4, with_cot=False)
    before = snapshot(root)
    with pytest.raises(Exception):  # noqa: B017 - pyarrow's error type is not the point
        write_cot_columns(root, {0: [{"role": "assistant", "content": object()}]})
    assert snapshot(root) == before


def test_rows_are_validated_before_anything_is_written():
    with pytest.raises(ReasoningFormatError, match="outside the PLAN's steps"):
        episode_rows(PLAN, [(0.0, think_for(4, GripperState.OPEN).replace("step 4", "step 9"))], [])


def test_rule_teacher_labels_every_episode_with_ten_thinks(tmp_path):
    root = build_dataset(tmp_path / "ds", episodes=2, frames=200, image_size=16, with_cot=False)
    assert annotate(root, rule_labeller()) == 2
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["features"]["language_persistent"]["dtype"] == "language"
    rows = pq.read_table(next((root / "data").rglob("*.parquet"))).column("language_persistent")[0].as_py()
    thinks = [row for row in rows if row["style"] == "subtask"]
    plan = next(row for row in rows if row["style"] == "plan")["content"]
    assert len(thinks) == 10
    for row in thinks:
        parse_think(row["content"], len(parse_plan(plan)))
    assert [row["timestamp"] for row in thinks] == sorted(row["timestamp"] for row in thinks)


def test_a_dataset_without_a_wrist_camera_is_refused(tmp_path):
    root = build_dataset(tmp_path / "ds", episodes=1, frames=4, with_cot=False, cameras=("observation.images.image",))
    with pytest.raises(ValueError, match="no wrist camera 'observation.images.image2'"):
        annotate(root, rule_labeller())


def test_unknown_task_strings_are_named(tmp_path):
    from lerobot_cotinyvla.data.paraphrase import libero_instructions

    root = build_dataset(tmp_path / "ds", episodes=1, frames=4, with_cot=False)
    known = set(libero_instructions()) - {"pick up the black bowl next to the ramekin and place it on the plate"}
    with pytest.raises(ValueError, match="'pick up the black bowl next to the ramekin.*not among LIBERO's 40"):
        annotate(root, rule_labeller(), known_instructions=known)
