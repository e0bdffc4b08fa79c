"""`cotinyvla annotate`: PLAN/THINK and paraphrase columns for any LeRobotDataset v3.

The robot's profile (`robot_profiles.py`, from `meta/info.json`'s `robot_type`) says where the
gripper's opening is in the state; everything about the dataset a teacher needs (the profile's
layout, the instructions the rule teacher parses, the camera a VLM teacher reads) is checked before
anything is labelled or written. Per episode a teacher gives one PLAN and THINKs at 10 uniformly
spaced chunks. Finished episodes go
to a journal (one JSON file each, written atomically) so a killed run resumes without losing or
repeating work; only when every episode is labelled are the columns written into the dataset, in one
atomic step (`cot_columns.write_cot_columns`), so a failed run leaves the dataset as it was.

The journal records the teacher's fingerprint (which teacher, model, sampling and the source of its
prompts and parsers): a run with another teacher refuses the journal instead of mixing its labels
in. Shards (`shard=(i, n)`: episodes whose index is i modulo n) label into one shared journal or
into their own, merged by `Journal.merge`; a run without a shard labels what is left and writes.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import logging
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
from tqdm import tqdm

from lerobot_cotinyvla.data.cot_columns import (
    episode_rows,
    finish_interrupted_write,
    labelled_chunk_starts,
    write_cot_columns,
)
from lerobot_cotinyvla.data.paraphrase import UnparaphrasableError
from lerobot_cotinyvla.envs.libero import THIRD_PERSON_KEY, WRIST_KEY
from lerobot_cotinyvla.errors import InputError, InputNotFoundError, OutputExistsError
from lerobot_cotinyvla.robot_profiles import RobotProfile, profile_for_dataset

logger = logging.getLogger(__name__)


@dataclass
class Episode:
    index: int
    instruction: str
    states: np.ndarray  # (T, state size)
    first_frame: int  # global dataset index of the episode's first frame
    fps: int


EpisodeLabeller = Callable[[Episode, RobotProfile], tuple[list[str], list[tuple[float, str]]]]


@dataclass(frozen=True)
class Labeller:
    """Labels one episode of a robot; ``fingerprint`` names everything its labels depend on but the
    robot's profile (`annotate` adds it); ``check_episodes`` refuses, before any labelling, episodes
    the teacher cannot label."""

    label_episode: EpisodeLabeller
    fingerprint: dict
    check_episodes: Callable[[list[Episode]], None] | None = None


def source_digest(*modules) -> str:
    """A digest of the modules' source: the prompts and parsers a teacher's labels come from."""
    return hashlib.sha256("".join(inspect.getsource(m) for m in modules).encode()).hexdigest()[:16]


def dataset_info(root: Path) -> dict:
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise InputNotFoundError(f"{root}: no meta/info.json; expected a LeRobotDataset v3 folder")
    return json.loads(info_path.read_text())


def dataset_cameras(features: dict, where: Path, third_person: str | None = None, wrist: str | None = None):
    """The (third-person, wrist) camera keys: the ones named (checked against the dataset), else the
    dataset's two `observation.images.*` features, the one named like a wrist camera being the wrist's."""
    cameras = sorted(
        k for k in features if k.startswith("observation.images.") and features[k]["dtype"] in ("image", "video")
    )
    for key, flag in ((third_person, "--third-person-camera"), (wrist, "--wrist-camera")):
        if key is not None and key not in cameras:
            raise InputError(f"{where}: {flag} {key!r} is not a camera of the dataset (cameras: {cameras})")
    if third_person is not None and wrist is not None:
        return third_person, wrist
    if {THIRD_PERSON_KEY, WRIST_KEY} <= set(cameras):
        return third_person or THIRD_PERSON_KEY, wrist or WRIST_KEY
    wrists = [key for key in cameras if "wrist" in key.removeprefix("observation.images.")]
    if len(cameras) != 2 or len(wrists) != 1:
        raise InputError(
            f"{where}: cannot tell the third-person and wrist cameras apart among {cameras}: name them with "
            "--third-person-camera and --wrist-camera"
        )
    other = next(key for key in cameras if key != wrists[0])
    return third_person or other, wrist or wrists[0]


def read_episodes(root: Path) -> list[Episode]:
    """Instruction, states and first global index of every episode of a LeRobotDataset v3."""
    info = dataset_info(root)
    tasks = pq.read_table(root / "meta" / "tasks.parquet").to_pandas()  # index: task string
    task_by_index = {int(row.task_index): name for name, row in tasks.iterrows()}
    rows: dict[int, dict] = {}
    for path in sorted((root / "data").glob("chunk-*/file-*.parquet")):
        table = pq.read_table(path, columns=["episode_index", "task_index", "index", "observation.state"]).to_pydict()
        for episode, task_index, index, state in zip(
            table["episode_index"], table["task_index"], table["index"], table["observation.state"], strict=True
        ):
            if task_index not in task_by_index:
                raise InputError(f"{path}: episode {episode} has task_index {task_index} missing from meta/tasks")
            entry = rows.setdefault(episode, {"task": task_by_index[task_index], "states": [], "first": index})
            entry["states"].append(state)
            entry["first"] = min(entry["first"], index)
    return [
        Episode(e, r["task"], np.asarray(r["states"], dtype=np.float32), r["first"], int(info["fps"]))
        for e, r in sorted(rows.items())
    ]


def check_known_instructions(episodes: list[Episode], known: set[str]) -> None:
    unknown = sorted({e.instruction for e in episodes} - known)
    if unknown:
        raise InputError(
            f"task string(s) {unknown} are not among LIBERO's 40 instructions or Franka Kitchen's 7; the "
            "paraphrase lexicon covers those only (pass --no-paraphrases to annotate PLAN/THINK alone)"
        )


class Journal:
    """One JSON file per finished episode (written to a temporary name and renamed into place), and
    `teacher.json`, the fingerprint of the teacher whose labels they are."""

    FINGERPRINT = "teacher.json"

    def __init__(self, folder: Path, fingerprint: dict):
        self.folder = folder
        marker = folder / self.FINGERPRINT
        if folder.is_dir() and any(folder.iterdir()) and not marker.is_file():
            raise OutputExistsError(f"journal: {folder} holds files but no {self.FINGERPRINT}; not a journal of ours")
        folder.mkdir(parents=True, exist_ok=True)
        try:  # first of several shards to start: write it; the others compare
            with marker.open("x") as file:
                json.dump(fingerprint, file, sort_keys=True)
        except FileExistsError:
            saved = json.loads(marker.read_text())
            if saved != fingerprint:
                raise InputError(
                    f"journal: {folder} holds labels of teacher {saved}, not of this run's {fingerprint}; a changed "
                    "teacher or prompt must not reuse them: move the journal away or pass --journal NEW_DIR"
                ) from None
        self.fingerprint = fingerprint

    def path(self, episode: int) -> Path:
        return self.folder / f"episode_{episode:06d}.json"

    def done(self) -> set[int]:
        return {int(p.stem.removeprefix("episode_")) for p in self.folder.glob("episode_*.json")}

    def write(self, episode: int, plan: list[str], thinks: list[tuple[float, str]]) -> None:
        staging = self.path(episode).with_suffix(".tmp")
        staging.write_text(json.dumps({"plan": plan, "thinks": thinks}))
        staging.replace(self.path(episode))

    def read(self, episode: int) -> tuple[list[str], list[tuple[float, str]]]:
        entry = json.loads(self.path(episode).read_text())
        return entry["plan"], [(float(t), text) for t, text in entry["thinks"]]

    def merge(self, other: Path) -> int:
        """Take in the episodes of another shard's journal (same teacher); how many were new."""
        source = Journal(other, self.fingerprint)
        new = 0
        for episode in sorted(source.done()):
            if episode in self.done():
                if self.read(episode) != source.read(episode):
                    raise InputError(f"journal: episode {episode} is labelled differently in {other} and {self.folder}")
                continue
            self.write(episode, *source.read(episode))
            new += 1
        return new

    def remove(self) -> None:
        """Delete the journal's own files, and the folder if nothing else is in it."""
        for path in [*self.folder.glob("episode_*.json"), *self.folder.glob("episode_*.tmp")]:
            path.unlink()
        (self.folder / self.FINGERPRINT).unlink()
        if not any(self.folder.iterdir()):
            self.folder.rmdir()


def annotate(
    root: str | Path,
    labeller: Labeller,
    *,
    journal_dir: str | Path | None = None,
    concurrency: int = 1,
    paraphrases: Callable[[str], list[str]] | None = None,
    known_instructions: set[str] | None = None,
    robot: RobotProfile | None = None,
    shard: tuple[int, int] | None = None,
    merge_journals: list[str | Path] = (),
) -> int:
    """Label the episodes (resuming from the journal) and write the columns; returns episodes labelled.

    With ``shard=(i, n)`` only episodes whose index is i modulo n are labelled, into the journal, and
    nothing is written into the dataset. ``merge_journals``: other shards' journals, taken in first.
    ``robot``: the robot's profile (default: the one `meta/info.json`'s robot_type names).
    ``paraphrases`` may raise `UnparaphrasableError`: such instructions get none, and are logged.
    """
    root = Path(root)
    if shard is not None and not 0 <= shard[0] < shard[1]:
        raise InputError(f"shard: expected I/N with 0 <= I < N, got {shard[0]}/{shard[1]}")
    finish_interrupted_write(root)  # a crashed write's moves, before anything reads the dataset
    info = dataset_info(root)
    robot = robot or profile_for_dataset(info)
    robot.check_features(info["features"], str(root))
    episodes = read_episodes(root)
    if known_instructions is not None:
        check_known_instructions(episodes, known_instructions)
    if labeller.check_episodes is not None:
        labeller.check_episodes(episodes)
    paraphrase_table = paraphrases_by_instruction(episodes, paraphrases) if shard is None else {}
    folder = Path(journal_dir) if journal_dir else root.parent / f".{root.name}.annotation-journal"
    # As JSON reads it back (lists, not tuples), so a resumed run compares like with like.
    journal = Journal(folder, json.loads(json.dumps({**labeller.fingerprint, "robot": asdict(robot)})))
    for other in merge_journals:
        logger.info("merged %d episode(s) from %s", journal.merge(Path(other)), other)
    mine = [e for e in episodes if shard is None or e.index % shard[1] == shard[0]]
    pending = [e for e in mine if e.index not in journal.done()]
    label_into_journal(journal, partial(labeller.label_episode, robot=robot), mine, pending, concurrency)
    if shard is not None:
        return len(mine)
    rows = {}
    for episode in episodes:
        plan, thinks = journal.read(episode.index)
        rows[episode.index] = episode_rows(plan, thinks, paraphrase_table.get(episode.instruction, []))
    write_cot_columns(root, rows)
    journal.remove()  # a later run (another teacher, say) must not reuse these labels
    return len(rows)


def paraphrases_by_instruction(episodes: list[Episode], paraphrases) -> dict[str, list[str]]:
    """Each instruction's paraphrases; the instructions ``paraphrases`` cannot paraphrase are logged
    with their episodes (training with paraphrase_prob > 0 refuses them, naming them again)."""
    if paraphrases is None:
        return {}
    table, unparaphrased = {}, {}
    for episode in episodes:
        instruction = episode.instruction
        if instruction not in table and instruction not in unparaphrased:
            try:
                table[instruction] = paraphrases(instruction)
            except UnparaphrasableError:
                unparaphrased[instruction] = []
        if instruction in unparaphrased:
            unparaphrased[instruction].append(episode.index)
    for instruction, indices in unparaphrased.items():
        logger.warning(
            "no paraphrases for %r (episode(s) %s): the controlled lexicon cannot paraphrase it; give paraphrases "
            "with --paraphrases JSON or train with --policy.paraphrase_prob=0",
            instruction,
            indices,
        )
    return table


def label_into_journal(
    journal: Journal, label_episode: Callable[[Episode], tuple], mine: list, pending: list, concurrency: int
) -> None:
    failures = []
    with (
        ThreadPoolExecutor(max_workers=max(1, concurrency)) as pool,
        tqdm(total=len(mine), initial=len(mine) - len(pending), desc="annotating", unit="episode") as progress,
    ):
        futures = {pool.submit(label_episode, episode): episode for episode in pending}
        for future in as_completed(futures):
            episode = futures[future]
            try:
                plan, thinks = future.result()
                journal.write(episode.index, plan, thinks)
            except Exception as e:  # one episode's failure must not lose the others' finished work
                failures.append((episode.index, e))
                logger.error("episode %d: %s", episode.index, e)
            progress.update()
    if failures:
        index, error = failures[0]
        raise RuntimeError(
            f"{len(failures)} episode(s) could not be labelled (first: episode {index}: {error}); finished "
            f"episodes are kept in {journal.folder}, run the same command again to resume"
        ) from error


def rule_labeller(chunk_size: int = 8, every_chunk: bool = False) -> Labeller:
    """The rule teacher; ``every_chunk`` labels every chunk instead of 10 per episode."""
    from lerobot_cotinyvla.data import rule_teacher

    return Labeller(
        lambda episode, robot: rule_teacher.think_labels(
            episode.instruction, episode.states, robot, episode.fps, chunk_size, every_chunk
        ),
        {
            "teacher": "rule",
            "chunk_size": chunk_size,
            "every_chunk": every_chunk,
            "source": source_digest(rule_teacher),
        },
        lambda episodes: rule_teacher.check_instructions({e.index: e.instruction for e in episodes}),
    )


def teacher_labeller(root: Path, teacher, chunk_size: int = 8, camera: str | None = None) -> Labeller:
    """PLAN from the first frame, THINKs at the labelled chunks, frames of ``camera`` (default: the
    dataset's third-person camera, `dataset_cameras`) read through LeRobotDataset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from lerobot_cotinyvla.data import http_teacher

    root = Path(root)
    camera = camera or dataset_cameras(dataset_info(root)["features"], root)[0]
    dataset = LeRobotDataset(repo_id=f"local/{root.name}", root=root)

    def frame(index: int) -> np.ndarray:
        image = dataset[index][camera]  # (3, H, W) float in [0, 1]
        return (image.permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)

    def label(episode: Episode, robot: RobotProfile) -> tuple[list[str], list[tuple[float, str]]]:
        plan = teacher.plan(episode.instruction, frame(episode.first_frame), robot)
        starts = labelled_chunk_starts(len(episode.states), chunk_size)
        num_chunks = -(-len(episode.states) // chunk_size)
        thinks = []
        for start in starts:
            state = episode.states[start]
            hint = robot.gripper_state(state)
            text = teacher.think(
                episode.instruction,
                plan,
                frame(episode.first_frame + start),
                state,
                hint,
                start // chunk_size,
                num_chunks,
                robot,
            )
            thinks.append((start / episode.fps, text))
        return plan, thinks

    endpoint = teacher.endpoint
    fingerprint = {
        "teacher": type(teacher).__name__,
        "model": endpoint.model,
        "temperature": endpoint.temperature,
        "extra_body": endpoint.extra_body,
        "chunk_size": chunk_size,
        "camera": camera,
        "source": source_digest(http_teacher),
    }
    return Labeller(label, fingerprint)
