"""Closed-loop tests that can fail: a policy trained by `lerobot-train` must do what it is told in `lerobot-eval`.

The default-run test takes the quickstart's setting: libero_goal's bowl to the stove and to the top of the
cabinet (one scene, one object, two places), the scripted expert's demonstrations from two init states per
task with two DART repeats (recorded and evaluated with the fast renderer), the quickstart's expert, CPU
preset and labels, then `lerobot-eval` on the paper's protocol config. Both tasks start from the same state
(the first task's init state 0 and scene, `--env.init_states_from`), each told its own instruction and judged
by its own goal predicate. From one start a policy that ignores its words acts the same under both
instructions (its generation is greedy), so it cannot solve both. A policy that replays nothing but what it
observes solves them only if observations, image orientation, chunk order and un-normalisation agree between
training and evaluation too. Four breaks each fail it (docs/closed_loop_test.md):

- The instruction. With it removed from the model's input (every task's episode prefix "Instruction: do the
  task", in training and evaluation) the stove task carried the bowl to the cabinet.
- Image orientation. lerobot-eval's first frames from the recorded init state (LeRobot's env factory, its
  LIBERO observation and observation conversion, the env processor) must match the recording's first
  frames, upright; with LeRobot's 180-degree turn undone they are far apart. The closed loop alone need not
  catch that break: from an init state it was trained on a policy can solve the episode from the proprio.
- Chunk order. The saved policy, fed the clean demonstration's observations step by step through
  `select_action` as lerobot-eval does, must execute each chunk closer to the recorded actions in its order
  than reversed. 8-step chunks are smooth enough that a reversed checkpoint can still solve its episode.
- Un-normalisation. Without the saved postprocessor's unnormaliser both episodes run to the cap.

The recording and the 3600 training steps take most of the test's time on one compute thread, so
`tests/conftest.py` starts them beside the run's first test and runs this test last
(`tests/support/closed_loop_training.py`). The one-task test (libero_spatial task 0 from one demonstration) is
slow: the two-task test covers what it did.
"""

import json
import os
from pathlib import Path

import pytest
import torch
from lerobot.configs.policies import PreTrainedConfig
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.envs import make_env, make_env_pre_post_processors, prepare_canonical_observation
from lerobot.policies.factory import get_policy_class, make_pre_post_processors
from lerobot.utils.constants import OBS_IMAGES

from lerobot_cotinyvla.envs.libero import PROTOCOL_SEED
from lerobot_cotinyvla.envs.libero_protocol import CoTinyVLALiberoEnv
from lerobot_cotinyvla.quickstart import QUICKSTART_SUITE, QUICKSTART_TASK_IDS
from tests.support.cli_runs import run_lerobot_eval
from tests.support.closed_loop_training import IMAGE_SIZE, record_label_and_train

pytestmark = pytest.mark.skipif(
    "COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets (../shared/libero-assets)"
)
CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def executed_on_the_demonstration(checkpoint: Path, dataset: Path) -> tuple[torch.Tensor, torch.Tensor, int]:
    """The actions the saved policy executes fed episode 0's recorded observations one env step at a time
    (loaded and called as lerobot-eval does), the recorded actions, and the steps each chunk is executed."""
    config = PreTrainedConfig.from_pretrained(checkpoint)
    config.device = "cpu"
    policy = get_policy_class(config.type).from_pretrained(checkpoint, config=config).eval()
    preprocessor, postprocessor = make_pre_post_processors(config, pretrained_path=str(checkpoint))
    demonstration = LeRobotDataset("local/closed_loop", root=dataset, episodes=[0])
    executed, recorded = [], []
    with torch.no_grad():
        for index in range(len(demonstration)):
            frame = demonstration[index]
            observation = {key: frame[key][None] for key in config.input_features}
            executed.append(postprocessor(policy.select_action(preprocessor({**observation, "task": [frame["task"]]}))))
            recorded.append(frame["action"])
    return torch.cat(executed), torch.stack(recorded), config.n_action_steps


def first_frames_seen_in_lerobot_eval(dataset: Path, suite: str, task_id: int) -> tuple[dict, dict]:
    """The cameras' first frames as lerobot-eval hands them to the policy in the task's first episode
    (LeRobot's env factory, observation conversion and env processor on this test's env settings), and the
    recording's first frames of its first episode (the task's clean episode from that init state)."""
    config = CoTinyVLALiberoEnv(
        task=suite, task_ids=[task_id], fast_render=True, observation_height=IMAGE_SIZE, observation_width=IMAGE_SIZE
    )
    env = make_env(config, n_envs=1)[suite][task_id]
    env_preprocessor, _ = make_env_pre_post_processors(config, None)
    try:
        observation, _ = env.reset(seed=[PROTOCOL_SEED])
        seen = env_preprocessor(prepare_canonical_observation(observation))
    finally:
        env.close()
    recorded = LeRobotDataset("local/closed_loop", root=dataset, episodes=[0])[0]
    cameras = [key for key in recorded if key.startswith(OBS_IMAGES)]
    return {key: seen[key][0] for key in cameras}, {key: recorded[key] for key in cameras}


def check_frames_and_chunk_order(dataset: Path, checkpoint: Path, suite: str, task_id: int) -> None:
    """lerobot-eval's first frames of the task's first episode must match the recording's (upright), and the saved
    policy fed the first demonstration must execute each chunk closer to the recorded actions in order than
    reversed."""
    seen, recorded_frames = first_frames_seen_in_lerobot_eval(dataset, suite, task_id)
    for camera, frame in seen.items():  # video-coded 64x64 frames: a few hundredths apart upright
        gap = (frame - recorded_frames[camera]).abs().mean()
        assert gap < 0.05, f"{camera}: lerobot-eval's first frame is {gap:.2f} off the recording's (orientation?)"
    executed, recorded, steps_per_chunk = executed_on_the_demonstration(checkpoint, dataset)
    chunks = len(executed) // steps_per_chunk * steps_per_chunk
    in_order = (executed[:chunks] - recorded[:chunks]).abs().mean()
    reversed_chunks = executed[:chunks].reshape(-1, steps_per_chunk, 7).flip(1).reshape(chunks, 7)
    assert in_order < (reversed_chunks - recorded[:chunks]).abs().mean(), "the chunk is executed out of order"


def evaluate(checkpoint: Path, suite: str, out: Path, *env_flags: str) -> list[dict]:
    """One episode per task on the suite's protocol config in lerobot-eval; the episodes' records."""
    flags = [
        f"--config_path={CONFIGS / 'env' / f'{suite}.yaml'}",
        f"--policy.path={checkpoint}",
        "--policy.device=cpu",
        *env_flags,
        "--env.fast_render=true",
        f"--env.observation_height={IMAGE_SIZE}",
        f"--env.observation_width={IMAGE_SIZE}",
        f"--env.records_dir={out / 'records'}",
        "--env.think_videos=none",
        "--eval.n_episodes=1",
        f"--output_dir={out}",
    ]
    run_lerobot_eval(flags, timeout=900)
    return [json.loads(line) for line in (out / "records" / "episodes.jsonl").open()]


@pytest.mark.slow
def test_a_policy_trained_on_one_demonstration_solves_its_task_in_lerobot_eval(tiny_backbone, tmp_path):
    """libero_spatial task 0 after 2000 training steps, within LeRobot's 280-step budget for the suite."""
    dataset, checkpoint = record_label_and_train(tmp_path, tiny_backbone, "libero_spatial", (0,), 1, 2000)
    check_frames_and_chunk_order(dataset, checkpoint, "libero_spatial", 0)
    (record,) = evaluate(
        checkpoint, "libero_spatial", tmp_path / "eval", "--env.task_ids=[0]", "--env.episode_length=280"
    )
    assert record["init_state"] == 0
    assert record["success"], f"not solved in {record['steps']} steps: {record['chunks'][-1]['think']}"


def does_what_each_instruction_says(dataset: Path, checkpoint: Path, out: Path) -> None:
    """The two-task test on a recording and checkpoint of its setting (`closed_loop_training.TWO_TASKS`)."""
    tasks, start = QUICKSTART_TASK_IDS, QUICKSTART_TASK_IDS[0]
    check_frames_and_chunk_order(dataset, checkpoint, QUICKSTART_SUITE, start)
    task_ids = ",".join(map(str, tasks))
    records = evaluate(
        checkpoint,
        QUICKSTART_SUITE,
        out / "eval",
        f"--env.task_ids=[{task_ids}]",
        f"--env.init_states_from=[{start},{start}]",
    )
    assert sorted(r["task_id"] for r in records) == sorted(tasks)
    for record in records:
        assert (record["init_state_task_id"], record["init_state"]) == (start, 0)
        steps, last = record["steps"], record["chunks"][-1]["think"]
        assert record["success"], f"{record['task']!r} from task {start}'s init state 0 ({steps} steps): {last}"


def test_a_policy_trained_on_two_tasks_of_one_scene_does_what_each_instruction_says(two_task_training, tmp_path):
    """The quickstart's tasks and training (libero_goal's bowl to the stove and to the top of the cabinet, two
    init states each, 3600 steps), both evaluated from the first task's init state 0, within LeRobot's budget
    for the suite. The recording and training ran beside the tests before this one (`two_task_training`)."""
    does_what_each_instruction_says(*two_task_training.result(), tmp_path)
