"""Closed-loop evaluation of a checkpoint in LeRobot's LIBERO env, keeping each episode's reasoning.

This is `lerobot-eval`'s own pipeline (`make_env`, `make_policy`, the policy and env processors,
`eval_policy_all`) called in process, so that the PLAN and THINKs the policy wrote survive the run:
`lerobot-eval` keeps only successes and rewards. Episode k of a task starts from init state k, with
`batch_size` 1 as here.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from lerobot.configs import PreTrainedConfig
from lerobot.envs.configs import LiberoEnv
from lerobot.envs.factory import make_env, make_env_pre_post_processors
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.scripts.lerobot_eval import eval_policy_all

from lerobot_cotinyvla.data.demos import success_table
from lerobot_cotinyvla.envs.libero import prepare_libero, suite_instructions


@dataclass
class ClosedLoopEpisode:
    suite: str
    task_id: int
    instruction: str
    success: bool
    reasoning: list[tuple[str | None, str | None]]  # (PLAN, THINK) of each chunk
    init_state: int  # episode k of a task starts from its init state k


@dataclass
class ClosedLoopResult:
    episodes: list[ClosedLoopEpisode]  # per task in order; episode k of a task starts from init state k
    info: dict  # eval_policy_all's result, as lerobot-eval writes it to eval_info.json
    trained_init_states: int  # init states 0..n-1 were in the training data; later ones are held out

    def split(self) -> dict[str, list[ClosedLoopEpisode]]:
        """The episodes from training init states and, if any, those from held-out ones."""
        parts = {
            "training init states": [e for e in self.episodes if e.init_state < self.trained_init_states],
            "held-out init states": [e for e in self.episodes if e.init_state >= self.trained_init_states],
        }
        return {name: episodes for name, episodes in parts.items() if episodes}

    def success_rates(self) -> dict[str, float]:
        return {name: sum(e.success for e in part) / len(part) for name, part in self.split().items()}

    def success_tables(self) -> str:
        """Markdown: success per task, for training and held-out init states apart."""
        return "\n\n".join(f"Episodes from {name}:\n\n{success_table(part)}" for name, part in self.split().items())


def evaluate_checkpoint(
    checkpoint: str | Path,
    *,
    suite: str,
    task_ids: list[int],
    episodes_per_task: int,
    episode_length: int,
    image_size: int,
    trained_init_states: int,
    seed: int = 0,
) -> ClosedLoopResult:
    """``episodes_per_task`` episodes of each task from init states 0, 1, ...; the first
    ``trained_init_states`` of them are the ones the checkpoint was trained on."""
    prepare_libero()
    env_config = LiberoEnv(
        task=suite,
        task_ids=task_ids,
        episode_length=episode_length,
        observation_height=image_size,
        observation_width=image_size,
    )
    policy_config = PreTrainedConfig.from_pretrained(checkpoint)
    policy_config.pretrained_path = Path(checkpoint)
    policy_config.device = "cpu" if not torch.cuda.is_available() else policy_config.device
    envs = make_env(env_config, n_envs=1)
    policy = make_policy(policy_config, env_cfg=env_config).eval()
    preprocessor, postprocessor = make_pre_post_processors(policy_config, pretrained_path=str(checkpoint))
    env_preprocessor, env_postprocessor = make_env_pre_post_processors(env_config, policy_config)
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
    policy.reset()  # closes the last episode's records
    instructions = suite_instructions(suite)
    outcomes = [
        (int(t["task_id"]), init_state, bool(success))
        for t in info["per_task"]
        for init_state, success in enumerate(t["metrics"]["successes"])
    ]
    episodes = [
        ClosedLoopEpisode(
            suite, task_id, instructions[task_id], success, [(c.plan, c.think) for c in chunks], init_state
        )
        for (task_id, init_state, success), chunks in zip(outcomes, policy.engine.finished, strict=True)
    ]
    return ClosedLoopResult(episodes, info, trained_init_states)


def write_closed_loop_report(result: ClosedLoopResult, out: Path) -> Path:
    """`eval_info.json` (as lerobot-eval writes it) and a markdown page: success per task, reasoning samples."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval_info.json").write_text(json.dumps(result.info, indent=2, default=str) + "\n")
    lines = [result.success_tables(), "", "PLAN and the first THINKs of each episode:", ""]
    for index, episode in enumerate(result.episodes, start=1):
        plan = episode.reasoning[0][0] if episode.reasoning else None
        lines.append(f"Episode {index} PLAN:\n\n```\n{plan}\n```\n")
        for chunk_index, (_, think) in enumerate(episode.reasoning[:3], start=1):
            lines.append(f"THINK of chunk {chunk_index}:\n\n```\n{think}\n```\n")
    report = out / "closed_loop.md"
    report.write_text("\n".join(lines) + "\n")
    return report
