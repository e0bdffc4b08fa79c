"""The OpenAI-compatible teacher against a local chat-completions server that misbehaves on purpose."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lerobot_cotinyvla.data.annotate import annotate, teacher_labeller
from lerobot_cotinyvla.data.cot_columns import CoTLabelIndex
from lerobot_cotinyvla.data.http_teacher import TeacherEndpoint, TeacherError, VisionLanguageTeacher
from lerobot_cotinyvla.reasoning import GripperState, parse_think
from tests.support.chat_server import ScriptedTeacher, serve
from tests.support.tiny_datasets import build_dataset

FRAME = np.zeros((16, 16, 3), dtype=np.uint8)
STATE = np.array([0, 0, 0, 0, 0, 0, 0.04, -0.04], dtype=np.float32)


@pytest.fixture
def server():
    started = []

    def start(**kwargs):
        teacher = ScriptedTeacher(**kwargs)
        http_server, url = serve(teacher)
        started.append(http_server)
        return teacher, url

    yield start
    for http_server in started:
        http_server.shutdown()


def endpoint(url: str, **overrides) -> TeacherEndpoint:
    return TeacherEndpoint(**{"base_url": url, "model": "teacher", "timeout_s": 1.0, "backoff_s": 0.01, **overrides})


def test_malformed_json_is_asked_again(server):
    teacher, url = server(faults={1: "malformed"})
    plan = VisionLanguageTeacher(endpoint(url)).plan("put the bowl on the plate", FRAME)
    assert plan == ["reach the bowl", "grasp the bowl", "place the bowl"]
    assert teacher.requests == 2 and teacher.prompts["reask"] == 1


def test_gripper_outside_the_vocabulary_is_asked_again(server):
    teacher, url = server(faults={1: "bad_gripper"})
    think = VisionLanguageTeacher(endpoint(url)).think(
        "put the bowl", ["a", "b"], FRAME, STATE, GripperState.OPEN, 0, 5
    )
    assert parse_think(think, 2).gripper is GripperState.OPEN
    assert teacher.requests == 2


def test_re_asking_is_bounded(server):
    teacher, url = server(faults={1: "malformed", 2: "malformed", 3: "malformed"})
    with pytest.raises(TeacherError, match="stayed invalid after 3 tries"):
        VisionLanguageTeacher(endpoint(url, max_reasks=2)).plan("put the bowl", FRAME)
    assert teacher.requests == 3


def test_http_500_and_timeouts_are_retried(server):
    teacher, url = server(faults={1: "http500", 2: "timeout"})
    plan = VisionLanguageTeacher(endpoint(url)).plan("put the bowl on the plate", FRAME)
    assert len(plan) == 3 and teacher.requests == 3


def test_retries_are_bounded(server):
    teacher, url = server(faults={i: "http500" for i in range(1, 10)})
    with pytest.raises(TeacherError, match="failed 3 times; last: HTTP 500"):
        VisionLanguageTeacher(endpoint(url, max_retries=2)).plan("put the bowl", FRAME)


def test_a_local_teacher_is_reached_in_hugging_face_offline_mode(server, monkeypatch):
    """Offline clusters set HF_HUB_OFFLINE=1 and serve the teacher with vLLM on localhost; huggingface_hub's
    session (InferenceClient, http_backoff) refuses every request in that mode, this client does not."""
    import huggingface_hub.constants

    monkeypatch.setattr(huggingface_hub.constants, "HF_HUB_OFFLINE", True)
    teacher, url = server(faults={1: "http500"})
    assert len(VisionLanguageTeacher(endpoint(url)).plan("put the bowl on the plate", FRAME)) == 3
    assert teacher.requests == 2


def test_api_key_comes_from_the_environment(server, monkeypatch, caplog):
    teacher, url = server(faults={1: "http500"})
    monkeypatch.setenv("TEACHER_KEY_FOR_TEST", "sk-secret-value")
    VisionLanguageTeacher(endpoint(url, api_key_env="TEACHER_KEY_FOR_TEST")).plan("put the bowl", FRAME)
    assert teacher.authorization[-1] == "Bearer sk-secret-value"
    assert "sk-secret-value" not in caplog.text


def test_annotation_with_the_http_teacher_labels_every_episode(server, tmp_path):
    teacher, url = server(faults={3: "http500", 5: "bad_gripper", 8: "malformed"})
    root = build_dataset(tmp_path / "ds", episodes=2, frames=24, image_size=16, with_cot=False)
    labeller = teacher_labeller(root, VisionLanguageTeacher(endpoint(url)))
    assert annotate(root, labeller, concurrency=2) == 2
    index = CoTLabelIndex.from_dataset(root)
    for episode in (0, 1):
        rows = index.rows_by_episode[episode]
        assert sum(row["style"] == "plan" for row in rows) == 1
        assert sum(row["style"] == "subtask" for row in rows) == 3  # 24 frames = 3 chunks
    assert teacher.prompts["reask"] == 2
    assert not (tmp_path / ".ds.annotation-journal").exists()


def test_a_killed_run_resumes_without_losing_or_repeating_work(server, tmp_path):
    teacher, url = server(delay_s=0.15)
    root = build_dataset(tmp_path / "ds", episodes=6, frames=16, image_size=16, with_cot=False)
    journal = tmp_path / "journal"
    command = [
        str(Path(sys.executable).with_name("cotinyvla")),
        "annotate",
        str(root),
        "--teacher",
        "http",
        "--base-url",
        url,
        "--model",
        "teacher",
        "--concurrency",
        "1",
        "--journal",
        str(journal),
        "--no-paraphrases",
    ]
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=dict(os.environ, HF_HUB_OFFLINE="1")
    )
    deadline = time.time() + 300
    while len(list(journal.glob("episode_*.json"))) < 2 and time.time() < deadline:
        time.sleep(0.05)
    process.send_signal(signal.SIGKILL)
    process.wait()
    finished = {p.name for p in journal.glob("episode_*.json")}
    assert 2 <= len(finished) < 6
    assert "language_persistent" not in (root / "meta" / "info.json").read_text()  # dataset untouched
    before = teacher.requests

    result = subprocess.run(command, capture_output=True, text=True, env=dict(os.environ, HF_HUB_OFFLINE="1"))
    assert result.returncode == 0, result.stderr[-3000:]
    # Each unfinished episode costs 1 PLAN + 2 THINK requests (16 frames = 2 chunks), finished ones nothing.
    # The killed run may have been in the middle of one more episode, whose requests count in `before`.
    assert teacher.requests - before == 3 * (6 - len(finished))
    index = CoTLabelIndex.from_dataset(root)
    assert sorted(index.rows_by_episode) == list(range(6))
    for rows in index.rows_by_episode.values():
        assert [row["style"] for row in rows] == ["plan", "subtask", "subtask"]


def test_llm_paraphrases_are_checked_for_the_objects(server):
    teacher, url = server(faults={1: "malformed"})
    paraphrases = VisionLanguageTeacher(endpoint(url)).paraphrase("put the bowl on the stove", 20)
    assert len(set(paraphrases)) == 20 and teacher.prompts["reask"] == 1


def test_llm_paraphrases_that_drop_an_object_are_refused():
    from lerobot_cotinyvla.data.http_teacher import parse_paraphrase_reply
    from lerobot_cotinyvla.reasoning import ReasoningFormatError

    reply = '{"paraphrases": ["set the bowl on the cooktop", "set the bowl on the table"]}'
    with pytest.raises(ReasoningFormatError, match="drop an object"):
        parse_paraphrase_reply(reply, "put the bowl on the stove", 2)


def test_a_journal_of_another_served_model_is_not_resumed(server, tmp_path):
    _, url = server()
    root = build_dataset(tmp_path / "ds", episodes=2, frames=24, image_size=16, with_cot=False)
    journal = tmp_path / "journal"
    first = teacher_labeller(root, VisionLanguageTeacher(endpoint(url)))
    annotate(root, first, journal_dir=journal, shard=(0, 2))
    other = teacher_labeller(root, VisionLanguageTeacher(endpoint(url, model="another-teacher")))
    assert (
        other.fingerprint["model"] == "another-teacher" and other.fingerprint["source"] == first.fingerprint["source"]
    )
    with pytest.raises(ValueError, match="holds labels of teacher"):
        annotate(root, other, journal_dir=journal)
    assert annotate(root, first, journal_dir=journal) == 2  # the same teacher resumes it


def test_an_so101_datasets_prompts_describe_the_so101_and_nothing_of_libero(server, tmp_path):
    from tests.support.tiny_datasets import build_so101_dataset

    teacher, url = server()
    root = build_so101_dataset(tmp_path / "so101", episodes=1, frames=16)
    assert annotate(root, teacher_labeller(root, VisionLanguageTeacher(endpoint(url)))) == 1
    prompts = "\n".join(teacher.conversations)
    assert "SO-101" in prompts and "gripper.pos (0 closed-100 open)" in prompts
    assert not [word for word in ("LIBERO", "Panda", "axis-angle", "finger") if word in prompts]
