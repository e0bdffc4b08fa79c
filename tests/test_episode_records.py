"""Episode records: the recorder joins a policy's chunks to the env's episodes, and `cotinyvla report` reads them.

The records here are written by the real `EpisodeRecorder` from `ChunkRecord`s published the way the engine
publishes them; only the episodes (which a LIBERO env would end) are chosen in the test.
"""

import json

import av
import numpy as np
import pytest

from lerobot_cotinyvla.eval.episode_records import EpisodeOutcome, EpisodeRecorder, read_records
from lerobot_cotinyvla.eval.think_video import ThinkVideoSelection
from lerobot_cotinyvla.policy.inference.records import publish_chunk
from lerobot_cotinyvla.reasoning import GripperState, format_plan
from lerobot_cotinyvla.report.files import report_json, report_markdown
from lerobot_cotinyvla.report.report import build_report
from tests.support.cot_labels import PLAN, think_text
from tests.support.eval_outputs import chunk, write_eval_info

OPEN_GAP, CLOSED_GAP = 0.08, 0.01  # metres between the fingers: OPEN and CLOSED by the teacher's thresholds


def outcome(task_id: int, episode: int, success: bool, steps: int = 24) -> EpisodeOutcome:
    return EpisodeOutcome("libero_spatial", task_id, "pick up the bowl", episode, episode, 1234, success, steps)


@pytest.fixture
def recorder(tmp_path):
    recorder = EpisodeRecorder(tmp_path / "run" / "records", ThinkVideoSelection("none"), fps=20)
    yield recorder
    recorder.close()


def record_episode(recorder, slot, result: EpisodeOutcome, chunks, gaps, frames=None) -> dict:
    recorder.start_episode(slot)
    for record in chunks:
        publish_chunk(slot, record)
    return recorder.finish_episode(slot, result, gaps, frames)


# Episode 0: phases 1, 2, 2, 3 (no regression); THINK gripper OPEN, OPEN, CLOSED, CLOSED against measured
# OPEN, CLOSED, CLOSED, CLOSED. Episode 1: phases 2, 1 (one regression), then a malformed, truncated span.
EPISODE_0 = [
    chunk(0, think_text(1, GripperState.OPEN)),
    chunk(8, think_text(2, GripperState.OPEN)),
    chunk(16, think_text(2, GripperState.CLOSED)),
    chunk(24, think_text(3, GripperState.CLOSED)),
]
GAPS_0 = [OPEN_GAP] * 8 + [CLOSED_GAP] * 17
EPISODE_1 = [
    chunk(0, think_text(2, GripperState.OPEN)),
    chunk(8, think_text(1, GripperState.OPEN)),
    chunk(16, "Phase: nonsense", malformed=True, truncated=True),
]
GAPS_1 = [OPEN_GAP] * 25


def test_a_record_joins_the_slots_chunks_to_its_episode_and_parses_the_think(recorder):
    other_slot = chunk(0, think_text(4, GripperState.CLOSED))
    recorder.start_episode(1)
    publish_chunk(1, other_slot)  # another env of the batch: not this episode's
    record = record_episode(recorder, 0, outcome(0, 0, True), EPISODE_0, GAPS_0)
    assert [c["step"] for c in record["chunks"]] == [0, 8, 16, 24]
    assert record["plan"] == format_plan(PLAN) and record["plan_steps"] == len(PLAN)
    first = record["chunks"][0]
    assert first["think_parsed"] == {"phase_step": 1, "phase": PLAN[0], "gripper": "OPEN", "next": PLAN[1]}
    assert [c["gripper_measured"] for c in record["chunks"]] == ["OPEN", "CLOSED", "CLOSED", "CLOSED"]
    assert read_records(recorder.root) == [record]  # appended as the episode ended


def test_a_malformed_think_is_recorded_raw_with_no_parsed_slots(recorder):
    record_episode(recorder, 0, outcome(0, 0, True), EPISODE_0, GAPS_0)
    # The batch goes on while other envs run: the policy computes chunks for this finished env too.
    publish_chunk(0, chunk(12, think_text(4, GripperState.CLOSED)))
    record = record_episode(recorder, 0, outcome(0, 1, False), EPISODE_1, GAPS_1)
    assert [c["step"] for c in record["chunks"]] == [0, 8, 16]  # the next episode of the slot starts afresh
    assert record["chunks"][2]["think"] == "Phase: nonsense" and record["chunks"][2]["think_parsed"] is None
    assert record["chunks"][2]["malformed"] and record["chunks"][2]["truncated"]


def test_a_records_dir_with_records_is_refused(recorder):
    record_episode(recorder, 0, outcome(0, 0, True), EPISODE_0, GAPS_0)
    with pytest.raises(FileExistsError, match="records_dir"):
        EpisodeRecorder(recorder.root, ThinkVideoSelection("none"), fps=20)
    assert len(read_records(recorder.root)) == 1


def write_run(recorder, successes=(True, False)) -> None:
    record_episode(recorder, 0, outcome(0, 0, successes[0]), EPISODE_0, GAPS_0)
    record_episode(recorder, 0, outcome(0, 1, successes[1]), EPISODE_1, GAPS_1)
    # The rest of lerobot-eval's last batch: an episode past n_episodes, which eval_info.json drops.
    record_episode(recorder, 1, outcome(0, 2, True), EPISODE_0, GAPS_0)
    write_eval_info(recorder.root.parent, {("libero_spatial", 0): [True, False]})


def test_the_report_gives_the_reasoning_consistency_of_the_records(recorder):
    write_run(recorder)
    report = build_report([str(recorder.root.parent)])
    overall = next(c for c in report.consistency if c.suite == "all")
    assert (overall.episodes, overall.chunks, overall.malformed, overall.truncated, overall.parsed) == (2, 7, 1, 1, 6)
    # Measured OPEN: episode 0's first chunk and episode 1's two parsed ones, all saying OPEN; measured CLOSED:
    # episode 0's last three, of which the first says OPEN.
    assert [(g.measured, g.chunks, g.agreeing) for g in overall.gripper] == [("OPEN", 3, 3), ("CLOSED", 3, 2)]
    assert (overall.phase_regressions, overall.phase_transitions) == (1, 4)
    assert overall.plan_steps_median == len(PLAN)
    assert "## Reasoning consistency" in report_markdown(report) and "1/4 (25.0%)" in report_markdown(report)
    assert report_json(report)["reasoning_consistency"][-1]["regression_rate"] == 0.25


def test_a_record_whose_success_differs_from_eval_info_is_an_error(recorder):
    write_run(recorder, successes=(True, True))
    with pytest.raises(ValueError, match="task 0 episode 1: the record's success is True, eval_info.json's is False"):
        build_report([str(recorder.root.parent)])


def test_an_episode_without_a_record_is_an_error_naming_it(recorder):
    record_episode(recorder, 0, outcome(0, 0, True), EPISODE_0, GAPS_0)
    write_eval_info(recorder.root.parent, {("libero_spatial", 0): [True, False]})
    with pytest.raises(ValueError, match="no record of libero_spatial task 0 episode 1"):
        build_report([str(recorder.root.parent)])


def test_an_episode_recorded_twice_is_an_error(recorder):
    write_run(recorder)
    lines = (recorder.root / "episodes.jsonl").read_text().splitlines()
    (recorder.root / "episodes.jsonl").write_text("\n".join([*lines, lines[0]]) + "\n")
    with pytest.raises(ValueError, match="line 4: libero_spatial task 0 episode 0 is recorded twice"):
        build_report([str(recorder.root.parent)])


def test_paired_runs_whose_episodes_started_from_different_init_states_are_an_error(tmp_path):
    runs = []
    for name, init_state in (("reference", 0), ("intervention", 3)):
        recorder = EpisodeRecorder(tmp_path / name / "records", ThinkVideoSelection("none"), fps=20)
        shifted = EpisodeOutcome("libero_spatial", 0, "pick up the bowl", 0, init_state, None, True, 24)
        record_episode(recorder, 0, shifted, EPISODE_0, GAPS_0)
        recorder.close()
        runs.append(str(write_eval_info(tmp_path / name, {("libero_spatial", 0): [True]})))
    with pytest.raises(
        ValueError, match=r"different scenes.*task 0 episode 0: init state 0 seed \S+ vs init state 3 seed"
    ):
        build_report(runs, paired=(runs[0], runs[1]))


@pytest.mark.parametrize(
    ("spec", "episode", "success", "selected"),
    [
        ("first:1", 0, True, True),
        ("first:1", 1, False, False),
        ("failures", 3, True, False),
        ("failures", 3, False, True),
        ("none", 0, False, False),
    ],
)
def test_think_video_selection(spec, episode, success, selected):
    assert ThinkVideoSelection(spec).selects(episode, success) is selected


@pytest.mark.parametrize("spec", ["first:0", "some", "first:x"])
def test_a_bad_video_selection_is_an_error_naming_the_field(spec):
    with pytest.raises(ValueError, match="think_videos"):
        ThinkVideoSelection(spec)


def test_a_selected_episode_gets_a_video_at_the_control_rate_with_one_frame_per_step(tmp_path):
    recorder = EpisodeRecorder(tmp_path / "records", ThinkVideoSelection("first:1"), fps=20)
    rng = np.random.default_rng(0)
    # Views of 16x16-pixel colour blocks (what the video codec keeps), different in every frame.
    blocks = [[rng.integers(0, 255, (4, 4, 3), dtype=np.uint8) for _ in range(2)] for _ in GAPS_0]
    frames = [[view.repeat(16, 0).repeat(16, 1) for view in views] for views in blocks]
    record = record_episode(recorder, 0, outcome(0, 0, True), EPISODE_0, GAPS_0, frames)
    recorder.close()
    with av.open(str(recorder.root / record["video"])) as container:
        stream = container.streams.video[0]
        decoded = [frame.to_ndarray(format="rgb24") for frame in container.decode(stream)]
        assert stream.average_rate == 20
    assert len(decoded) == len(GAPS_0)
    # Both 64-px views side by side, enlarged 4x to give the caption room, the caption beneath them.
    assert decoded[0].shape[1] == 2 * 256 and decoded[0].shape[0] > 256
    np.testing.assert_allclose(decoded[0][32:256:64, 32:256:64], blocks[0][0], atol=30)  # block centres
    caption = decoded[-1][256:]
    assert (caption < 128).mean() > 0.01  # text drawn on the white panel
    assert json.loads((recorder.root / "episodes.jsonl").read_text())["video"] == record["video"]
