"""What an evaluation leaves for `cotinyvla report`, made by the tests: lerobot-eval's `eval_info.json` and the
`ChunkRecord`s the policy publishes per chunk."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot_cotinyvla.policy.inference.records import STAGES, ChunkRecord
from lerobot_cotinyvla.reasoning import format_plan
from tests.support.cot_labels import PLAN


def write_eval_info(folder: Path, per_task: dict[tuple[str, int], list[bool]]) -> Path:
    """An eval_info.json as `lerobot-eval` (eval_policy_all) writes it, tasks in the order given."""
    folder.mkdir(parents=True, exist_ok=True)
    tasks, groups = [], {}
    for (suite, task_id), successes in per_task.items():
        rewards = [float(s) for s in successes]
        videos = [f"{folder}/videos/{suite}_{task_id}/eval_episode_{k}.mp4" for k in range(len(successes))]
        metrics = {"sum_rewards": rewards, "max_rewards": rewards, "successes": successes, "video_paths": videos}
        tasks.append({"task_group": suite, "task_id": task_id, "metrics": {**metrics, "predicted_video_paths": []}})
        groups.setdefault(suite, []).extend(successes)

    def aggregate(successes: list[bool]) -> dict:
        rate = sum(successes) / len(successes)
        return {"avg_sum_reward": rate, "avg_max_reward": rate, "pc_success": 100 * rate, "n_episodes": len(successes)}

    everything = [s for successes in groups.values() for s in successes]
    info = {
        "per_task": tasks,
        "per_group": {suite: aggregate(successes) for suite, successes in groups.items()},
        "overall": {**aggregate(everything), "eval_s": 1.0, "eval_ep_s": 0.1},
    }
    (folder / "eval_info.json").write_text(json.dumps(info, indent=2))
    return folder


def chunk(step: int, think: str | None, malformed: bool = False, truncated: bool = False) -> ChunkRecord:
    """The record of a chunk generated at ``step`` of an episode under the tests' PLAN."""
    return ChunkRecord(
        step=step,
        plan=format_plan(PLAN),
        think=think,
        think_ids=None,
        generated_tokens=5,
        forward_passes=2,
        truncated=truncated,
        malformed=malformed,
        initial=step == 0,
        seconds=0.5,
        stage_seconds=dict.fromkeys(STAGES, 0.1),
        streamed_frame_seconds=0.0,
        peak_memory_bytes=None,
    )
