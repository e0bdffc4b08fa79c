"""Franka Kitchen as a second embodiment: the env, its expert, and record -> annotate -> lerobot-train ->
lerobot-eval with 9-dim states and actions."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from gymnasium_robotics.envs.franka_kitchen.kitchen_env import BONUS_THRESH, OBS_ELEMENT_GOALS, OBS_ELEMENT_INDICES
from lerobot.envs.factory import descriptor_features, make_env, make_env_pre_post_processors
from lerobot.envs.utils import env_to_policy_features, prepare_canonical_observation, preprocess_observation

from lerobot_cotinyvla.data.demos import expert_task_ids, record_demos
from lerobot_cotinyvla.data.kitchen_expert import KitchenExpert
from lerobot_cotinyvla.envs.kitchen import (
    KITCHEN_JOINTS,
    KITCHEN_SUITE,
    KITCHEN_TASKS,
    CoTinyVLAKitchenEnv,
    KitchenTaskEnv,
    kitchen_instructions,
    make_kitchen_env,
)
from lerobot_cotinyvla.reasoning import GripperState
from lerobot_cotinyvla.robot_profiles import FRANKA_KITCHEN
from tests.support.batches import policy_features
from tests.support.cli_runs import local_training_args, tiny_policy_args

MICROWAVE, LIGHT_SWITCH = 0, 1
SIZE = 48
REFERENCES = Path(__file__).parent / "data" / "lerobot_0_6_references"
REFERENCE = "kitchen_t0/rollout0"  # make_references.py's CoTinyVLAKitchenEnv(task_ids=[0], 32x32, episode_length=20)


def run_expert(env) -> tuple[bool, int, list[dict]]:
    observation, _ = env.reset(seed=0)
    kitchen = env.unwrapped
    expert = KitchenExpert(kitchen.model, kitchen.data, kitchen.task)
    observations = [observation]
    while True:
        observation, reward, terminated, truncated, info = env.step(expert.act())
        observations.append(observation)
        if terminated or truncated:
            return info["is_success"], len(observations) - 1, observations


def first_policy_observation(env, config: CoTinyVLAKitchenEnv, seeds: list[int]) -> dict[str, torch.Tensor]:
    """What lerobot-eval's rollout hands the policy's preprocessor after ``env.reset(seed=seeds)``: the
    observation in LeRobot's keys and tensors, then the env's own processor."""
    observation, _ = env.reset(seed=seeds)
    prepare = (
        prepare_canonical_observation if env.metadata.get("canonical_observations", False) else preprocess_observation
    )
    env_preprocessor, _ = make_env_pre_post_processors(config, None)
    batch = env_preprocessor(prepare(observation))
    return {key: value for key, value in batch.items() if isinstance(value, torch.Tensor)}


def close_all(envs: dict) -> None:
    for tasks in envs.values():
        for env in tasks.values():
            env.close()


@pytest.mark.parametrize("task_id", [MICROWAVE, LIGHT_SWITCH])
def test_the_expert_completes_its_sub_task_and_only_then_does_the_episode_succeed(task_id):
    env = make_kitchen_env(task_id, image_size=SIZE, episode_length=250)
    try:
        success, steps, observations = run_expert(env)
        name = KITCHEN_TASKS[task_id][0]
        qpos = env.unwrapped.data.qpos
        assert success and steps < 200, f"{name}: success={success} after {steps} steps"
        # Gymnasium-Robotics' own completion test, on the joints of this sub-task.
        assert np.linalg.norm(qpos[OBS_ELEMENT_INDICES[name]] - OBS_ELEMENT_GOALS[name]) < BONUS_THRESH
        assert observations[-1]["agent_pos"] == pytest.approx(qpos[:9], abs=0.01)
    finally:
        env.close()


def test_an_idle_arm_is_cut_at_the_episode_length_without_success():
    env = make_kitchen_env(MICROWAVE, image_size=SIZE, episode_length=5)
    try:
        env.reset(seed=0)
        ends = [env.step(np.zeros(9))[2:] for _ in range(5)]
        assert [truncated for _, truncated, _ in ends] == [False] * 4 + [True]
        assert not any(terminated or info["is_success"] for terminated, _, info in ends)
    finally:
        env.close()


def test_the_wrist_camera_rides_on_the_hand_and_the_views_differ():
    env = KitchenTaskEnv(LIGHT_SWITCH, image_size=SIZE)
    try:
        first, _ = env.reset(seed=0)
        assert first["pixels"]["image"].shape == first["pixels"]["image2"].shape == (SIZE, SIZE, 3)
        assert first["pixels"]["image"].dtype == np.uint8
        assert np.abs(first["pixels"]["image"].astype(int) - first["pixels"]["image2"]).mean() > 10
        expert = KitchenExpert(env.model, env.data, env.task)
        for _ in range(15):
            env.step(expert.act())
        camera = env._camera(wrist=True)
        el, az = np.radians(camera.elevation), np.radians(camera.azimuth)
        view = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        position = camera.lookat - camera.distance * view
        hand = env.data.site_xpos[env.model.site("end_effector").id]
        approach = env.data.site_xmat[env.model.site("end_effector").id].reshape(3, 3)[:, 2]
        assert np.linalg.norm(position - hand) < 0.15  # behind the fingertips, not somewhere in the room
        assert view @ approach > 0.9  # looking where the hand points
        third = env.render()
        assert np.array_equal(third, env._render(wrist=False))  # Gymnasium's render() is the third view
    finally:
        env.close()


def test_lerobot_eval_gives_the_first_observation_lerobot_0_6_gave():
    """Same suite, task, seed, instruction and observation (names and values) as `create_envs` on LeRobot 0.6.1."""
    expected = json.loads((REFERENCES / "first_observations_lerobot_0_6.json").read_text())[REFERENCE]
    arrays = np.load(REFERENCES / "first_observations_lerobot_0_6.npz")
    reference = {key.removeprefix(f"{REFERENCE}/"): arrays[key] for key in arrays.files if key.startswith(REFERENCE)}
    config = CoTinyVLAKitchenEnv(task_ids=[0], observation_height=32, observation_width=32, episode_length=20)
    envs = make_env(config, n_envs=1, use_async_envs=False)
    try:
        assert {group: list(tasks) for group, tasks in envs.items()} == {expected["group"]: [expected["task_id"]]}
        env = envs[expected["group"]][expected["task_id"]]
        batch = first_policy_observation(env, config, expected["seeds_passed"])
        assert sorted(batch) == sorted(reference)
        for key, value in reference.items():
            np.testing.assert_array_equal(batch[key].numpy(), value, err_msg=key)
        assert list(env.call("task_description")) == expected["task"]
        assert env.call("_max_episode_steps") == (20,)
    finally:
        close_all(envs)


def test_envs_in_worker_processes_give_the_observations_of_envs_in_this_process():
    """lerobot-eval's default `--eval.use_async_envs=true` runs a batch of two or more in worker processes."""
    config = CoTinyVLAKitchenEnv(task_ids=[LIGHT_SWITCH], observation_height=SIZE, observation_width=SIZE)
    batches = {}
    for use_async_envs in (False, True):
        envs = make_env(config, n_envs=2, use_async_envs=use_async_envs)
        try:
            env = envs[KITCHEN_SUITE][LIGHT_SWITCH]
            batches[use_async_envs] = first_policy_observation(env, config, [3, 4])
            assert list(env.call("task_description")) == ["turn on the light switch"] * 2
        finally:
            close_all(envs)
    assert sorted(batches[True]) == sorted(batches[False])
    for key, value in batches[False].items():
        assert torch.equal(batches[True][key], value), key
    assert not torch.equal(*batches[False]["observation.state"])  # each env reset with its own seed


def test_the_suite_has_one_task_id_per_sub_task_with_its_instruction():
    envs = make_env(CoTinyVLAKitchenEnv(observation_height=16, observation_width=16, episode_length=5), n_envs=1)
    try:
        assert list(envs) == [KITCHEN_SUITE] and list(envs[KITCHEN_SUITE]) == list(range(len(KITCHEN_TASKS)))
        instructions = []
        for env in envs[KITCHEN_SUITE].values():
            env.reset(seed=0)
            instructions += env.call("task_description")
        assert instructions == kitchen_instructions()
    finally:
        close_all(envs)


def test_lerobot_eval_reads_nine_dim_features_and_the_third_person_video_from_the_env():
    config = CoTinyVLAKitchenEnv(task_ids=[MICROWAVE], observation_height=SIZE, observation_width=SIZE)
    envs = make_env(config, n_envs=1)
    alone = KitchenTaskEnv(MICROWAVE, image_size=SIZE)
    try:
        vector = envs[KITCHEN_SUITE][MICROWAVE]
        config.features = descriptor_features(vector.descriptor)  # as lerobot-eval does before building the policy
        features = env_to_policy_features(config)
        assert features["observation.state"].shape == (9,) and features["action"].shape == (9,)
        assert (
            features["observation.images.image"].shape == features["observation.images.image2"].shape == (3, SIZE, SIZE)
        )
        assert set(first_policy_observation(vector, config, [0])) == set(features) - {"action"}
        assert vector.descriptor.robot_type == FRANKA_KITCHEN.robot_type
        state = next(spec for spec in vector.descriptor.features if spec.name == "observation.state")
        assert state.names == KITCHEN_JOINTS  # the names `cotinyvla demos` gives the state
        third_person, _ = alone.reset(seed=0)
        assert np.array_equal(vector.render()[0], third_person["pixels"]["image"])  # lerobot-eval's videos
    finally:
        alone.close()
        close_all(envs)


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"task_ids": [9]}, "task_ids: 9 is not a Franka Kitchen task id"),
        ({"task_ids": []}, "task_ids: expected at least one Franka Kitchen task id"),
        ({"observation_height": 48, "observation_width": 64}, "observation_height/observation_width: square"),
        ({"episode_length": 0}, "episode_length: expected at least 1 control step"),
        ({"task": "libero_spatial"}, "task: cotinyvla_kitchen has one suite, 'franka_kitchen'"),
    ],
)
def test_the_config_names_a_bad_field(fields, message):
    with pytest.raises(ValueError, match=message):
        CoTinyVLAKitchenEnv(**fields)


def test_a_recording_starts_with_the_observation_lerobot_eval_gives_at_its_seed(tmp_path):
    """Episode e of `cotinyvla demos --suite franka_kitchen` is the env reset with seed e, as lerobot-eval sees it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    record_demos(tmp_path / "demos", [(KITCHEN_SUITE, LIGHT_SWITCH)], max_steps=120, image_size=SIZE, workers=1)
    first_frame = LeRobotDataset("local/cotinyvla_libero_demos", root=tmp_path / "demos")[0]
    config = CoTinyVLAKitchenEnv(task_ids=[LIGHT_SWITCH], observation_height=SIZE, observation_width=SIZE)
    envs = make_env(config, n_envs=1)
    try:
        batch = first_policy_observation(envs[KITCHEN_SUITE][LIGHT_SWITCH], config, [0])
    finally:
        close_all(envs)
    for key, value in batch.items():
        assert torch.equal(first_frame[key], value[0]), key


def test_kitchen_gripper_states_read_the_two_finger_openings():
    closed = [0.0] * 7 + [0.002, 0.001]
    assert FRANKA_KITCHEN.gripper_state([0.0] * 7 + [0.04, 0.04]) is GripperState.OPEN
    assert FRANKA_KITCHEN.gripper_state(closed) is GripperState.CLOSED
    ten = {"observation.state": {"shape": [10]}, "action": {"names": None}}
    with pytest.raises(ValueError, match="observation.state: robot profile 'franka_kitchen' expects 9 entries"):
        FRANKA_KITCHEN.check_features(ten, "kitchen")


def test_the_policy_takes_its_state_and_action_sizes_from_the_features(make_config, stats):
    from lerobot.configs import FeatureType, PolicyFeature

    from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy

    config = make_config(
        input_features=policy_features(state_dim=9), output_features={"action": PolicyFeature(FeatureType.ACTION, (9,))}
    )
    model = CoTinyVLAPolicy(config).model
    assert (config.state_dim, config.action_dim) == (9, 9)
    assert model.proprio_projector[0].in_features == 9
    assert model.action_head[-1].out_features == config.chunk_size * 9


def test_libero_and_kitchen_tasks_cannot_share_a_dataset(tmp_path):
    with pytest.raises(ValueError, match="tasks: franka_kitchen and LIBERO tasks have different state"):
        record_demos(tmp_path / "mixed", [("franka_kitchen", 0), ("libero_spatial", 0)])
    assert not (tmp_path / "mixed").exists()


def command(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def run(args: list[str], timeout: int = 1200) -> subprocess.CompletedProcess:
    result = subprocess.run(
        args, capture_output=True, text=True, timeout=timeout, env=dict(os.environ, HF_HUB_OFFLINE="1")
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    return result


def test_record_annotate_train_and_evaluate_on_the_kitchen(tiny_backbone, tmp_path):
    """The whole job with 9-dim states and actions: the policy takes its sizes from the dataset."""
    data = tmp_path / "kitchen"
    assert expert_task_ids("franka_kitchen") == [MICROWAVE, LIGHT_SWITCH]
    results = record_demos(data, [("franka_kitchen", LIGHT_SWITCH)], max_steps=120, image_size=SIZE)
    assert [r.success for r in results] == [True]
    info = json.loads((data / "meta" / "info.json").read_text())
    assert info["fps"] == 12 and info["features"]["action"]["shape"] == [9]
    assert info["features"]["observation.state"]["shape"] == [9]
    run([command("cotinyvla"), "annotate", str(data)])

    train = tmp_path / "train"
    run(
        [
            command("lerobot-train"),
            *tiny_policy_args(tiny_backbone),
            *local_training_args(data),
            "--dataset.repo_id=local/cotinyvla_kitchen",
            "--steps=3",
            "--save_freq=3",
            f"--output_dir={train}",
        ]
    )
    checkpoint = train / "checkpoints" / "000003" / "pretrained_model"
    saved = json.loads((checkpoint / "config.json").read_text())
    assert (saved["state_dim"], saved["action_dim"]) == (9, 9)

    out = tmp_path / "eval"
    run(
        [
            command("lerobot-eval"),
            f"--policy.path={checkpoint}",
            "--policy.device=cpu",
            f"--config_path={Path(__file__).parents[1] / 'configs' / 'env' / 'kitchen.yaml'}",
            f"--env.task_ids=[{LIGHT_SWITCH}]",
            "--env.episode_length=10",
            f"--env.observation_height={SIZE}",
            f"--env.observation_width={SIZE}",
            "--eval.n_episodes=1",
            "--eval.batch_size=1",
            f"--output_dir={out}",
        ]
    )
    evaluation = json.loads((out / "eval_info.json").read_text())
    assert evaluation["overall"]["n_episodes"] == 1
    assert list(evaluation["per_group"]) == ["franka_kitchen"]
