"""CoT and paraphrase columns: written atomically, read back per frame."""

import errno
import json
import os

import pyarrow.parquet as pq
import pytest

from lerobot_cotinyvla.data import cot_columns
from lerobot_cotinyvla.data.annotate import annotate, rule_labeller
from lerobot_cotinyvla.data.cot_columns import CoTLabelIndex, episode_rows, write_cot_columns
from lerobot_cotinyvla.reasoning import GripperState, ReasoningFormatError, parse_plan, parse_think
from tests.support.cot_labels import PLAN, think_text
from tests.support.tiny_datasets import build_dataset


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


def test_a_write_that_fails_part_way_leaves_the_dataset_as_it_was(tmp_path, monkeypatch):
    """The write fails once its new data file and `meta/info.json` are staged beside the old ones (the disk
    fills up as the first is synced): it removes them again, and the dataset is byte for byte as it was."""
    root = build_dataset(tmp_path / "ds", episodes=1, frames=4, with_cot=False)
    before = snapshot(root)
    synced = []

    def disk_full(path):
        synced.append(path.relative_to(root).as_posix())
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))

    monkeypatch.setattr(cot_columns, "sync", disk_full)
    with pytest.raises(OSError, match=os.strerror(errno.ENOSPC)) as failure:
        write_cot_columns(root, {0: episode_rows(PLAN, [(0.0, think_text(1, GripperState.OPEN))], [])})
    assert failure.value.errno == errno.ENOSPC and synced == ["data/chunk-000/file-000.parquet.tmp"]
    assert snapshot(root) == before


def test_rows_are_validated_before_anything_is_written():
    with pytest.raises(ReasoningFormatError, match="outside the PLAN's steps"):
        episode_rows(PLAN, [(0.0, think_text(4, GripperState.OPEN).replace("step 4", "step 9"))], [])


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


def test_only_a_teacher_that_reads_frames_needs_the_cameras(tmp_path):
    """The rule teacher reads no image: one camera (or none) is no reason to refuse; the VLM teacher
    must know which camera is the third-person one."""
    from lerobot_cotinyvla.data.annotate import teacher_labeller
    from lerobot_cotinyvla.data.http_teacher import TeacherEndpoint, VisionLanguageTeacher

    root = build_dataset(tmp_path / "ds", episodes=1, frames=4, with_cot=False, cameras=("observation.images.top",))
    teacher = VisionLanguageTeacher(TeacherEndpoint("http://127.0.0.1:9/v1", "teacher"))
    with pytest.raises(ValueError, match=r"cannot tell the third-person and wrist cameras apart among \['observation"):
        teacher_labeller(root, teacher)
    assert annotate(root, rule_labeller()) == 1


def test_unknown_task_strings_are_named(tmp_path):
    from lerobot_cotinyvla.data.paraphrase import libero_instructions

    root = build_dataset(tmp_path / "ds", episodes=1, frames=4, with_cot=False)
    known = set(libero_instructions()) - {"pick up the black bowl next to the ramekin and place it on the plate"}
    with pytest.raises(ValueError, match="'pick up the black bowl next to the ramekin.*not among LIBERO's 40"):
        annotate(root, rule_labeller(), known_instructions=known)


def language_columns(root):
    return [
        pq.read_table(p).column("language_persistent").to_pylist() for p in sorted((root / "data").rglob("*.parquet"))
    ]


@pytest.fixture
def unlabelled(tmp_path):
    """Two copies of one unlabelled 4-episode dataset, and the labels an unsharded run writes."""
    import shutil

    reference = build_dataset(tmp_path / "reference", episodes=4, frames=120, image_size=16, with_cot=False)
    work = tmp_path / "work"
    shutil.copytree(reference, work)
    annotate(reference, rule_labeller())
    return work, language_columns(reference)


def test_shards_label_into_their_own_journals_and_merge_into_the_unsharded_labels(unlabelled, tmp_path):
    root, expected = unlabelled
    before = snapshot(root)
    journals = [tmp_path / f"journal{i}" for i in range(2)]
    for i, journal in enumerate(journals):  # e.g. two machines
        assert annotate(root, rule_labeller(), journal_dir=journal, shard=(i, 2)) == 2
    assert snapshot(root) == before  # shards write nothing into the dataset
    assert annotate(root, rule_labeller(), journal_dir=tmp_path / "final", merge_journals=journals) == 4
    assert language_columns(root) == expected
    assert not (tmp_path / "final").exists()


def test_a_journal_of_another_teacher_is_refused_and_kept(unlabelled, tmp_path):
    root, _ = unlabelled
    journal = tmp_path / "journal"
    annotate(root, rule_labeller(), journal_dir=journal, shard=(0, 2))
    kept = snapshot(journal)
    with pytest.raises(ValueError, match="a changed teacher or prompt must not reuse them"):
        annotate(root, rule_labeller(chunk_size=4), journal_dir=journal)
    assert snapshot(journal) == kept


def test_a_folder_that_is_not_a_journal_is_refused_and_untouched(unlabelled, tmp_path):
    root, _ = unlabelled
    folder = tmp_path / "my_notes"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    with pytest.raises(FileExistsError, match="not a journal of ours"):
        annotate(root, rule_labeller(), journal_dir=folder)
    assert (folder / "notes.txt").read_text() == "mine" and len(list(folder.iterdir())) == 1


def test_a_write_killed_between_its_file_moves_is_finished_by_the_next_run(unlabelled, tmp_path, monkeypatch):
    from pathlib import Path

    root, expected = unlabelled
    real_replace, moves = Path.replace, []

    def crash_after_the_first_move(self, target):
        if str(self).endswith(".parquet.tmp") or str(self).endswith("info.json.tmp"):
            if moves:
                raise KeyboardInterrupt  # the process dies here: one file moved, the others not
            moves.append(target)
        return real_replace(self, target)

    monkeypatch.setattr(Path, "replace", crash_after_the_first_move)
    with pytest.raises(KeyboardInterrupt):
        annotate(root, rule_labeller(), journal_dir=tmp_path / "journal")
    monkeypatch.setattr(Path, "replace", real_replace)
    assert len(moves) == 1
    with pytest.raises(RuntimeError, match="was interrupted"):
        CoTLabelIndex.from_dataset(root)  # a half-moved dataset is never read as labelled
    annotate(root, rule_labeller(), journal_dir=tmp_path / "journal")
    assert language_columns(root) == expected
    assert json.loads((root / "meta" / "info.json").read_text())["features"]["language_persistent"]
    CoTLabelIndex.from_dataset(root)
