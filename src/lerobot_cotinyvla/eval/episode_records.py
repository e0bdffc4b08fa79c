"""Per-episode evaluation records: what `lerobot-eval`'s `eval_info.json` cannot hold.

`--env.type=cotinyvla_libero --env.records_dir=DIR` appends one JSON line to `DIR/episodes.jsonl`
as each episode ends (flushed and synced, so a crashed run keeps every finished episode):

- the episode: suite (lerobot-eval's task group), task id and text, episode index (its position in
  `eval_info.json`'s `successes` of the task), init-state index, seed, success, steps, and in the
  robustness suite the perturbation (axis, level, what was changed);
- per chunk a CoTinyVLA policy computed: the env step, the THINK (raw and its parsed slots, or null
  where it does not parse), the gripper state measured from the fingers' gap at that step, the
  truncated / malformed flags, latency and stage times; the episode's PLAN once.

The env knows the episode and measures the robot; the policy's engine publishes its chunks
(`records.publish_chunk`). Both live in lerobot-eval's process when the vector env is synchronous,
which is why records need `--eval.use_async_envs=false` for batches above one. Any policy gets
the episode fields; chunks are CoTinyVLA's.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections import defaultdict
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from lerobot_cotinyvla.errors import InputError, InputNotFoundError, OutputExistsError
from lerobot_cotinyvla.eval.think_video import ThinkVideoSelection, write_think_video
from lerobot_cotinyvla.policy.inference.records import ChunkRecord, listen_to_chunks
from lerobot_cotinyvla.reasoning import ReasoningFormatError, parse_plan, parse_think
from lerobot_cotinyvla.robot_profiles import LIBERO_PANDA

RECORDS_FILE = "episodes.jsonl"
VIDEOS_FOLDER = "videos"


@dataclass
class EpisodeOutcome:
    """What the env knows of one finished episode."""

    suite: str
    task_id: int
    task: str
    episode: int
    init_state: int
    seed: int | None
    success: bool
    steps: int
    perturbation: dict | None = None  # the robustness suite's axis, level and what they changed
    init_state_task_id: int | None = None  # the task whose init state and scene it started from (None: its own)


class EpisodeRecorder:
    """Joins the chunks a policy computes for env slot j with the episode that slot is running."""

    def __init__(self, root: str | Path, videos: ThinkVideoSelection, fps: int):
        self.root = Path(root)
        self.file = self.root / RECORDS_FILE
        if self.file.exists():
            raise OutputExistsError(
                f"records_dir: {self.file} holds an earlier run's records; choose a new records_dir"
            )
        self.root.mkdir(parents=True, exist_ok=True)
        self.file.touch()
        self.videos = videos
        self.fps = fps
        self.chunks: dict[int, list[ChunkRecord]] = defaultdict(list)
        self.stop_listening = listen_to_chunks(self.add_chunk)
        self.open_envs = 0

    def start_episode(self, slot: int) -> None:
        self.chunks[slot] = []

    def add_chunk(self, slot: int, record: ChunkRecord) -> None:
        self.chunks[slot].append(record)

    def wants_video(self, episode: int) -> bool:
        """Whether an episode may get a video (before its outcome is known: frames must be kept)."""
        return self.videos.may_select(episode)

    def finish_episode(
        self,
        slot: int,
        outcome: EpisodeOutcome,
        gripper_gaps: list[float],
        frames: list[list[np.ndarray]] | None,
    ) -> dict:
        """Append the episode's record (and write its THINK video if selected); returns the record."""
        chunks = [chunk for chunk in self.chunks.pop(slot, []) if chunk.step < len(gripper_gaps)]
        record = episode_record(outcome, chunks, gripper_gaps)
        if frames and self.videos.selects(outcome.episode, outcome.success):
            video = self.root / VIDEOS_FOLDER / f"{outcome.suite}_task{outcome.task_id}_episode{outcome.episode}.mp4"
            write_think_video(video, frames, record, self.fps)
            record["video"] = str(video.relative_to(self.root))
        with self.file.open("a") as handle:
            handle.write(json.dumps(record) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
        return record

    def attach(self) -> None:
        """An env started recording through this recorder (at its first reset: LeRobot builds each task's envs
        when the task runs and closes them after it); a recorder that stopped listening listens again."""
        self.open_envs += 1
        if self.stop_listening is None:
            self.stop_listening = listen_to_chunks(self.add_chunk)

    def detach(self) -> None:
        """An env that recorded through this recorder closed; with the last one it stops listening for chunks."""
        self.open_envs -= 1
        if self.open_envs == 0:
            self.close()

    def close(self) -> None:
        """Stop listening for the policy's chunks."""
        if self.stop_listening is not None:
            self.stop_listening()
            self.stop_listening = None

    def __reduce__(self):
        # An env in a worker process (`--eval.use_async_envs=true`) would get a copy that hears no chunk.
        raise InputError(
            "records_dir: records join the policy's chunks in lerobot-eval's process; with --eval.batch_size "
            "above one pass --eval.use_async_envs=false"
        )


def episode_record(outcome: EpisodeOutcome, chunks: list[ChunkRecord], gripper_gaps: list[float]) -> dict:
    plan = chunks[0].plan if chunks else None
    plan_steps = None
    if plan is not None:
        with contextlib.suppress(ReasoningFormatError):
            plan_steps = len(parse_plan(plan))
    return {
        **asdict(outcome),
        "plan": plan,
        "plan_steps": plan_steps,
        "chunks": [chunk_entry(chunk, plan_steps, gripper_gaps[chunk.step]) for chunk in chunks],
        "video": None,
    }


def chunk_entry(chunk: ChunkRecord, plan_steps: int | None, gripper_gap: float) -> dict:
    parsed = None
    if chunk.think is not None:
        try:
            think = parse_think(chunk.think, plan_steps)
            parsed = {
                "phase_step": think.step,
                "phase": think.phase,
                "gripper": think.gripper.value,
                "next": think.next_action,
            }
        except ReasoningFormatError:
            pass
    return {
        "step": chunk.step,
        "think": chunk.think,
        "think_parsed": parsed,
        "gripper_measured": LIBERO_PANDA.gripper_state_of_opening(gripper_gap).value,
        "gripper_gap_m": round(gripper_gap, 5),
        "truncated": chunk.truncated,
        "malformed": chunk.malformed,
        "initial": chunk.initial,
        "generated_tokens": chunk.generated_tokens,
        "seconds": chunk.seconds,
        "stage_seconds": chunk.stage_seconds,
    }


def read_records(path: str | Path) -> list[dict]:
    """The records of a run (its records_dir or the episodes.jsonl), with a clear error on a broken line."""
    path = Path(path)
    file = path / RECORDS_FILE if path.is_dir() else path
    if not file.is_file():
        raise InputNotFoundError(f"{path}: no {RECORDS_FILE} (write it with --env.records_dir)")
    records = []
    for number, line in enumerate(file.read_text().splitlines(), start=1):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as e:
            raise InputError(f"{file}, line {number}: not a JSON record ({e.msg})") from e
    return records
