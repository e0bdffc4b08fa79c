"""Closed-loop evaluation of a checkpoint on LIBERO, as `lerobot-eval` runs it, with its records and report.

This is `lerobot-eval`'s own pipeline (`make_env`, the env's features from its descriptor and the
checkpoint checked against them, `make_policy`, the policy and env processors, `eval_policy_all`)
called in process on `--env.type=cotinyvla_libero`: episode k of a task starts
from init state k, and every episode leaves a record (PLAN, THINKs, measured gripper) in
``out/records`` beside the run's ``eval_info.json``, with a THINK video of each task's first episode;
`cotinyvla report` reads that folder as it reads any lerobot-eval output.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.envs import close_envs, descriptor_features, make_env, make_env_pre_post_processors, validate_checkpoint
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.scripts.lerobot_eval import eval_policy_all

from lerobot_cotinyvla.data.demos import success_table
from lerobot_cotinyvla.envs.libero import PROTOCOL_SEED, prepare_libero
from lerobot_cotinyvla.envs.libero_protocol import CoTinyVLALiberoEnv
from lerobot_cotinyvla.eval.episode_records import read_records
from lerobot_cotinyvla.eval.run_folder import RECORDS_FOLDER
from lerobot_cotinyvla.report.files import write_report
from lerobot_cotinyvla.report.report import build_report


@dataclass
class ClosedLoopEpisode:
    suite: str
    task_id: int
    instruction: str
    success: bool
    reasoning: list[tuple[str | None, str | None]]  # (PLAN, THINK) of each chunk
    init_state: int  # episode k of a task starts from its init state k
    video: Path | None  # the THINK video
    init_state_task_id: int  # the task whose init state (and scene) it started from: its own or, swapped, another's


@dataclass
class ClosedLoopResult:
    episodes: list[ClosedLoopEpisode]  # per task in order; episode k of a task starts from init state k
    info: dict  # eval_policy_all's result, as lerobot-eval writes it to eval_info.json
    trained_init_states: int  # init states 0..n-1 were in the training data; later ones are held out
    folders: list[Path]  # the evaluations' output folders (eval_info.json, records)

    def split(self) -> dict[str, list[ClosedLoopEpisode]]:
        """The episodes from training init states and, if any, from held-out ones, each from the task's own
        init states and, if any, swapped: from another task's (the same scene told another instruction)."""
        parts: dict[str, list[ClosedLoopEpisode]] = {}
        for episode in self.episodes:
            states = "training" if episode.init_state < self.trained_init_states else "held-out"
            swapped = " of another task, swapped instructions" if episode.init_state_task_id != episode.task_id else ""
            parts.setdefault(f"{states} init states{swapped}", []).append(episode)
        order = ["training init states", "held-out init states"]
        return dict(sorted(parts.items(), key=lambda part: order.index(part[0]) if part[0] in order else len(order)))

    def success_rates(self) -> dict[str, float]:
        return {name: sum(e.success for e in part) / len(part) for name, part in self.split().items()}

    def success_tables(self) -> str:
        """Markdown: success per task, for training and held-out init states and swapped instructions apart."""
        return "\n\n".join(f"Episodes from {name}:\n\n{success_table(part)}" for name, part in self.split().items())

    def __add__(self, other: ClosedLoopResult) -> ClosedLoopResult:
        """Two evaluations of one checkpoint as one result (each keeps its own eval_info.json)."""
        return ClosedLoopResult(
            self.episodes + other.episodes,
            {"evaluations": [self.info, other.info]},
            self.trained_init_states,
            self.folders + other.folders,
        )


def evaluate_checkpoint(
    checkpoint: str | Path,
    out: Path,
    *,
    suite: str,
    task_ids: list[int],
    episodes_per_task: int,
    episode_length: int | None,
    image_size: int,
    trained_init_states: int,
    seed: int = PROTOCOL_SEED,
    fast_render: bool = False,
    init_states_from: list[int] | None = None,
    first_episode: int = 0,
    policy_overrides: dict[str, Any] | None = None,
) -> ClosedLoopResult:
    """``episodes_per_task`` episodes of each task from init states ``first_episode``, ``first_episode + 1``, ...;
    init states below ``trained_init_states`` are the ones the checkpoint was trained on (``fast_render``,
    ``init_states_from``, ``first_episode``: see `CoTinyVLALiberoEnv`). ``policy_overrides`` set fields of the
    saved policy config, as lerobot-eval's ``--policy.FIELD=VALUE`` do (a test-time intervention). Writes
    ``out``'s ``eval_info.json`` (as lerobot-eval does) and its records folder."""
    prepare_libero()
    out.mkdir(parents=True, exist_ok=True)
    env_config = CoTinyVLALiberoEnv(
        task=suite,
        task_ids=task_ids,
        episode_length=episode_length,
        observation_height=image_size,
        observation_width=image_size,
        records_dir=str(out / RECORDS_FOLDER),
        think_videos="first:1",
        fast_render=fast_render,
        init_states_from=init_states_from,
        first_episode=first_episode,
    )
    policy_config = PreTrainedConfig.from_pretrained(checkpoint)
    if policy_overrides:  # a new config, so that its __post_init__ checks the values
        policy_config = dataclasses.replace(policy_config, **policy_overrides)
    policy_config.pretrained_path = Path(checkpoint)
    policy_config.device = "cpu" if not torch.cuda.is_available() else policy_config.device
    envs = make_env(env_config, n_envs=1)
    try:
        env_preprocessor, env_postprocessor = make_env_pre_post_processors(env_config, policy_config)
        descriptor = next(env for tasks in envs.values() for env in tasks.values()).descriptor
        env_config.features = descriptor_features(descriptor)
        validate_checkpoint(
            descriptor, policy_config, {}, env_preprocessor=env_preprocessor, env_postprocessor=env_postprocessor
        )
        policy = make_policy(policy_config, env_cfg=env_config).eval()
        preprocessor, postprocessor = make_pre_post_processors(policy_config, pretrained_path=str(checkpoint))
        with torch.no_grad():
            info = eval_policy_all(
                envs,
                policy,
                env_preprocessor,
                env_postprocessor,
                preprocessor,
                postprocessor,
                n_episodes=episodes_per_task,
                start_seed=seed,
            )
    finally:
        close_envs(envs)
    (out / "eval_info.json").write_text(json.dumps(info, indent=2, default=str) + "\n")
    episodes = [
        ClosedLoopEpisode(
            r["suite"],
            r["task_id"],
            r["task"],
            r["success"],
            [(r["plan"], c["think"]) for c in r["chunks"]],
            r["init_state"],
            out / RECORDS_FOLDER / r["video"] if r["video"] else None,
            r["init_state_task_id"],
        )
        for r in sorted(read_records(out / RECORDS_FOLDER), key=lambda r: (r["task_id"], r["episode"]))
    ]
    return ClosedLoopResult(episodes, info, trained_init_states, [out])


def write_closed_loop_report(result: ClosedLoopResult, out: Path) -> Path:
    """In ``out`` (the first evaluation's folder): `cotinyvla report`'s files of the result's evaluations under
    ``report/`` and a markdown page, ``closed_loop.md``: success per task, reasoning samples, the THINK videos."""
    write_report(build_report([str(folder) for folder in result.folders]), out / "report")
    lines = [result.success_tables(), "", "PLAN and the first THINKs of each episode:", ""]
    for index, episode in enumerate(result.episodes, start=1):
        plan = episode.reasoning[0][0] if episode.reasoning else None
        video = f" (THINK video: {os.path.relpath(episode.video, out)})" if episode.video else ""
        start = f"init state {episode.init_state} of task {episode.init_state_task_id}"
        outcome = "solved" if episode.success else "not solved"
        lines.append(f"Episode {index}, task {episode.task_id} from {start}, {outcome}: {episode.instruction!r}")
        lines.append(f"\nPLAN{video}:\n\n```\n{plan}\n```\n")
        for chunk_index, (_, think) in enumerate(episode.reasoning[:3], start=1):
            lines.append(f"THINK of chunk {chunk_index}:\n\n```\n{think}\n```\n")
    report = out / "closed_loop.md"
    report.write_text("\n".join(lines) + "\n")
    return report
