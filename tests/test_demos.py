"""Recording expert episodes: noisy repeats start where their clean episode started and then leave its path."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from lerobot_cotinyvla.data.demos import DEFAULT_SEED, check_recording_matches, record_demos, recording_arguments
from lerobot_cotinyvla.data.scripted_expert import ExpertSettings

needs_libero = pytest.mark.skipif(
    "COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets (../shared/libero-assets)"
)


@needs_libero
def test_noisy_repeat_starts_from_its_init_state_and_is_pushed_off_the_clean_path(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    results = record_demos(
        tmp_path / "demos",
        [("libero_spatial", 0)],
        max_steps=30,
        image_size=32,
        keep_failures=True,
        noisy_repeats=1,
        action_noise=0.3,
    )
    assert [(r.init_state, r.action_noise) for r in results] == [(0, 0.0), (0, 0.3)]
    dataset = LeRobotDataset("local/cotinyvla_libero_demos", root=tmp_path / "demos")
    states = np.stack([dataset[i]["observation.state"].numpy() for i in range(len(dataset))])
    clean, noisy = states[:30], states[30:]
    np.testing.assert_allclose(noisy[0], clean[0], atol=1e-6)  # same init state, not the next one
    assert np.abs(noisy[-1, :3] - clean[-1, :3]).max() > 0.005  # metres: the noise moved the arm
    # The recording keeps its arguments: the same ones match, another episode count is named with both values.
    asked = recording_arguments(
        [("libero_spatial", 0)], 1, 30, 32, DEFAULT_SEED, True, 1, 0.3, expert=ExpertSettings(), fast_render=False
    )
    check_recording_matches(tmp_path / "demos", asked)
    with pytest.raises(ValueError, match=r"episodes_per_task: recorded 1, asked 2\); remove it or choose a new folder"):
        check_recording_matches(tmp_path / "demos", {**asked, "episodes_per_task": 2})


def test_a_folder_without_recorded_arguments_is_not_taken_for_a_matching_recording(tmp_path):
    (tmp_path / "old" / "meta").mkdir(parents=True)
    asked = recording_arguments(
        [("libero_spatial", 0)], 1, 30, 32, 0, False, 0, 0.2, expert=ExpertSettings(), fast_render=False
    )
    with pytest.raises(ValueError, match=r"no meta/cotinyvla_recording.json"):
        check_recording_matches(tmp_path / "old", asked)


@pytest.mark.parametrize(("repeats", "noise"), [(-1, 0.3), (1, 0.0), (1, 1.5)])
def test_noisy_repeat_settings_out_of_range_are_refused_before_anything_is_written(tmp_path, repeats, noise):
    with pytest.raises(ValueError, match="noisy_repeats"):
        record_demos(tmp_path / "demos", [("libero_spatial", 0)], noisy_repeats=repeats, action_noise=noise)
    assert not (tmp_path / "demos").exists()


@needs_libero
def test_episodes_recorded_side_by_side_are_the_ones_recorded_one_after_another(tmp_path):
    """Two simulator processes write the same dataset, in the same order, as one."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    tasks = [("libero_spatial", 0), ("libero_spatial", 1)]
    columns = {}
    for workers in (1, 2):
        results = record_demos(
            tmp_path / f"demos{workers}", tasks, max_steps=12, image_size=32, keep_failures=True, workers=workers
        )
        assert [(r.task_id, r.steps) for r in results] == [(0, 12), (1, 12)]
        dataset = LeRobotDataset("local/cotinyvla_libero_demos", root=tmp_path / f"demos{workers}")
        rows = [dataset[i] for i in range(len(dataset))]
        columns[workers] = {
            key: np.stack([row[key].numpy() for row in rows])
            for key in ("observation.state", "action", "observation.images.image", "observation.images.image2")
        }
        columns[workers]["task"] = [row["task"] for row in rows]
    for key, one_after_another in columns[1].items():
        np.testing.assert_array_equal(np.asarray(columns[2][key]), np.asarray(one_after_another), err_msg=key)
    assert columns[1]["task"][0] != columns[1]["task"][-1]  # both tasks are in it, task 0 first


def test_workers_below_one_are_refused(tmp_path):
    with pytest.raises(ValueError, match="workers=0: expected at least 1"):
        record_demos(tmp_path / "demos", [("libero_spatial", 0)], workers=0)
    assert not (tmp_path / "demos").exists()


@needs_libero
def test_lerobot_eval_starts_each_training_init_state_in_its_recorded_scene(tmp_path):
    """A LIBERO scene is its init state and its seed (the seed places the cabinet and the other fixtures):
    the protocol env's episode k at the protocol's seed is the recording's episode k, pixel for pixel."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.envs import make_env, make_env_pre_post_processors, prepare_canonical_observation

    from lerobot_cotinyvla.envs.libero import PROTOCOL_SEED, prepare_libero
    from lerobot_cotinyvla.envs.libero_protocol import CoTinyVLALiberoEnv

    record_demos(
        tmp_path / "demos",
        [("libero_spatial", 1)],
        episodes_per_task=2,
        max_steps=1,
        image_size=64,
        keep_failures=True,
        workers=1,
    )
    dataset = LeRobotDataset("local/cotinyvla_libero_demos", root=tmp_path / "demos")
    prepare_libero()
    config = CoTinyVLALiberoEnv(
        task="libero_spatial", task_ids=[1], episode_length=5, observation_height=64, observation_width=64
    )
    env = make_env(config, n_envs=1, use_async_envs=False)["libero_spatial"][1]
    env_preprocessor, _ = make_env_pre_post_processors(config, None)
    try:
        for episode in range(2):  # lerobot-eval seeds episode k with seed + k
            raw, _ = env.reset(seed=[PROTOCOL_SEED + episode])
            observation = env_preprocessor(prepare_canonical_observation(raw))
            recorded = dataset[episode]
            for key in ("observation.images.image", "observation.images.image2", "observation.state"):
                np.testing.assert_array_equal(observation[key][0].numpy(), recorded[key].numpy(), err_msg=key)
    finally:
        env.close()


@needs_libero
def test_a_recorded_episode_goes_on_after_the_bowl_lands_until_the_fingers_are_open(tmp_path):
    """LIBERO counts the bowl on the plate a few steps after the fingers start to open; the recording keeps
    the expert's whole release (`gripper_steps` frames that hold still with the fingers open) after it."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    settings = ExpertSettings(via_tolerance=0.03)
    (result,) = record_demos(
        tmp_path / "demos", [("libero_spatial", 2)], image_size=32, expert=settings, fast_render=True
    )
    assert result.success
    actions = LeRobotDataset("local/cotinyvla_libero_demos", root=tmp_path / "demos").hf_dataset["action"]
    gripper = np.array([float(action[6]) for action in actions])
    released = int(np.flatnonzero(np.diff(np.sign(gripper)) < 0)[-1]) + 1  # the first frame of the release
    assert len(gripper) - released == settings.gripper_steps and (gripper[released:] < 0).all()


def test_the_quickstart_refuses_a_recording_made_for_other_tasks_before_it_trains(tmp_path):
    """A second quickstart in the same folder with other `--task-ids` must not train on the first one's
    recording (whose init states it would then split by its own arguments)."""
    from lerobot_cotinyvla import quickstart
    from lerobot_cotinyvla.errors import InputError

    suite, (first, *_) = quickstart.QUICKSTART_SUITE, quickstart.QUICKSTART_TASK_IDS
    recorded = [(suite, task_id) for task_id in quickstart.QUICKSTART_TASK_IDS]
    other = next(task_id for task_id in range(10) if task_id not in quickstart.QUICKSTART_TASK_IDS)
    arguments = recording_arguments(
        recorded, 2, 250, 64, DEFAULT_SEED, False, 2, 0.2, expert=quickstart.QUICKSTART_EXPERT, fast_render=True
    )
    (tmp_path / "dataset" / "meta").mkdir(parents=True)
    (tmp_path / "dataset" / "meta" / "cotinyvla_recording.json").write_text(json.dumps(arguments))
    with pytest.raises(
        InputError, match=rf"tasks: recorded \[\['{suite}', {first}\], .*asked \[\['{suite}', {other}\]\]"
    ):
        quickstart.quickstart(
            tmp_path,
            task_ids=[other],
            episodes_per_task=2,
            max_steps=250,
            train_steps=10,
            batch_size=8,
            eval_max_steps=9,
        )
    assert not (tmp_path / "train").exists()


@needs_libero
def test_noisy_repeats_push_the_arm_over_the_object_but_not_on_the_way_down_to_the_grasp():
    """The noise ends where the expert starts down to the grasp, several steps before the fingers close:
    pushed around at the bottom the proportional controller creeps there with the fingers open."""
    from lerobot_cotinyvla.data.expert_episodes import EpisodeRun, EpisodeSimulator

    simulator = EpisodeSimulator(
        max_steps=60, image_size=32, seed=DEFAULT_SEED, action_noise=0.2, settings=ExpertSettings(via_tolerance=0.03)
    )
    env = simulator.env("libero_spatial", 2)
    executed = []
    step = env.step
    env.step = lambda action: (executed.append(np.array(action)), step(action))[1]
    try:
        _, frames = simulator(EpisodeRun("libero_spatial", 2, 0, repeat=1))
    finally:
        simulator.close()
    labels = np.stack([frame["action"] for frame in frames])
    pushed = np.flatnonzero(np.abs(np.stack(executed) - labels).max(axis=1) > 0)
    closing = int(np.flatnonzero(labels[:, 6] > 0)[0])
    assert len(pushed) >= 10 and pushed[0] < 3  # the approach over the object, from its first steps
    assert pushed[-1] < closing - 5, (pushed[-1], closing)
