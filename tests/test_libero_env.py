"""LeRobot's LIBERO env on the offline assets, driven by CoTinyVLA (the real simulator, rendered on the CPU)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import av
import numpy as np
import pytest
import yaml
from lerobot.envs import make_env

from lerobot_cotinyvla.envs.libero import (
    LIBERO_SUITES,
    THIRD_PERSON_KEY,
    episode_seed,
    libero_task_env_class,
    make_task_env,
    policy_observation,
    prepare_libero,
    task_env_settings,
)
from lerobot_cotinyvla.envs.libero_protocol import CoTinyVLALiberoEnv, envhub_observation
from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.eval.episode_records import read_records
from lerobot_cotinyvla.report.report import build_report

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
pytestmark = pytest.mark.skipif(
    "COTINYVLA_LIBERO_ASSETS" not in os.environ, reason="needs the offline LIBERO assets (../shared/libero-assets)"
)


def test_policy_returns_valid_actions_for_libero_observations(libero_policy):
    policy, preprocessor, postprocessor, _ = libero_policy
    env = make_task_env("libero_spatial", 0, image_size=96)
    try:
        raw, _ = env.reset(seed=0)
        policy.reset()
        for _ in range(3):
            observation = policy_observation(raw)
            assert observation["observation.state"].shape == (1, 8)
            observation["task"] = [env.task_description]
            action = postprocessor(policy.select_action(preprocessor(observation)))
            assert action.shape == (1, 7)
            raw, _, _, _, _ = env.step(action[0].numpy())
        assert isinstance(raw["pixels"]["image"], np.ndarray) and raw["pixels"]["image"].std() > 0
    finally:
        env.close()


@pytest.mark.parametrize("batch_size", [1, 2])
def test_lerobot_eval_runs_a_libero_episode_with_a_cotinyvla_checkpoint(libero_policy, tmp_path, batch_size):
    *_, folder = libero_policy
    # The batched run also compiles its generation passes (traced by the eager backend on the CPU),
    # under lerobot-eval's inference mode.
    compiled = ["--policy.compile_generation=true", "--policy.compile_backend=eager"] if batch_size > 1 else []
    prepare_libero()
    command = [
        str(Path(sys.executable).with_name("lerobot-eval")),
        f"--policy.path={folder}",
        "--policy.device=cpu",
        "--env.type=libero",
        "--env.task=libero_spatial",
        "--env.task_ids=[0]",
        "--env.episode_length=10",
        "--env.observation_height=96",
        "--env.observation_width=96",
        f"--eval.n_episodes={batch_size}",
        f"--eval.batch_size={batch_size}",
        "--policy.test_time_intervention=occlude_wrist",  # intervention fields reach the policy from the CLI
        f"--output_dir={tmp_path / 'eval'}",
        *compiled,
    ]
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=900, env=dict(os.environ, HF_HUB_OFFLINE="1")
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == batch_size
    compiling = "generation passes compile with torch.compile(backend='eager', mode=None)"
    assert (compiling in result.stdout + result.stderr) == bool(compiled)


def protocol_config(episode_length: int, fast_render: bool = False, **fields) -> CoTinyVLALiberoEnv:
    prepare_libero()
    fields = {"task": "libero_spatial", "task_ids": [0], "observation_height": 64, "observation_width": 64, **fields}
    return CoTinyVLALiberoEnv(episode_length=episode_length, fast_render=fast_render, **fields)


def protocol_vector_env(n_envs: int, episode_length: int):
    """Task 0's batch as lerobot-eval builds it (LeRobot's `make_env`)."""
    return make_env(protocol_config(episode_length), n_envs=n_envs, use_async_envs=False)["libero_spatial"][0]


def test_a_batchs_next_rollout_starts_the_episodes_after_its_last_whatever_ended_first():
    """Sub-env j of a batch of 3 runs episodes j, 3 + j, ...: steps after every episode has ended start nothing,
    and its fourth episode's first observation is a batch of one's fourth."""
    batch = protocol_vector_env(n_envs=3, episode_length=2)
    single = protocol_vector_env(n_envs=1, episode_length=2)
    try:
        batch.reset(seed=[7, 8, 9])
        for _ in range(4):  # two steps end every episode (truncated); LeRobot steps no finished sub-env
            _, _, terminated, truncated, _ = batch.step(np.zeros((3, 7), dtype=np.float32))
        assert truncated.all() and not terminated.any()
        second, _ = batch.reset(seed=[10, 11, 12])
        for episode in range(4):  # lerobot-eval's seeds for episodes 0-3 of a batch of one
            fourth, _ = single.reset(seed=[7 + episode])
        for key, value in fourth.items():
            np.testing.assert_array_equal(value[0], second[key][0], err_msg=key)
        assert not np.array_equal(second[THIRD_PERSON_KEY][0], second[THIRD_PERSON_KEY][1])
    finally:
        batch.close()
        single.close()


def test_fast_render_renders_every_episode_from_its_first_frame():
    """`--env.fast_render=true`: each episode's first observation (after LIBERO's hard reset builds a new
    renderer) comes from the fast renderer, not from LIBERO's."""
    first_frames = {}
    for fast in (False, True):  # one env at a time: robosuite renders into the GL context made current last
        (sub_env,) = protocol_config(2, fast_render=fast).vector_envs(n_envs=1)["libero_spatial"][0].envs
        try:
            for episode in range(2):
                observation, _ = sub_env.reset(seed=7 + episode)
                frame = observation["pixels"]["image"]
                first_frames[fast, episode] = frame
                if fast:  # the state the reset left, rendered again now: by the fast renderer
                    raw = sub_env._format_raw_obs(sub_env._env.env._get_observations(force_update=True))
                    np.testing.assert_array_equal(frame, envhub_observation(raw)["pixels"]["image"])
        finally:
            sub_env.close()
    for episode in range(2):
        difference = np.abs(first_frames[True, episode].astype(int) - first_frames[False, episode].astype(int))
        assert difference.mean() > 0.5, f"episode {episode}: the fast env rendered as LIBERO does"


def test_episodes_run_step_for_step_as_in_lerobots_own_env():
    """This package's LIBERO env builds the scene once less and renders only the frames its reset returns: two
    episodes' observations (each reset's and each step's, frames and state) are LeRobot's `LiberoEnv`'s."""
    from lerobot.sim.integrations.libero import LiberoEnv

    prepare_libero()
    settings = task_env_settings("libero_spatial", 0, 32)
    actions = np.random.default_rng(0).uniform(-1, 1, (2, 2, 7)).astype(np.float32)
    episodes = {}
    for env_class in (LiberoEnv, libero_task_env_class()):  # one env at a time (robosuite's GL contexts)
        env = env_class(**settings)
        try:
            episodes[env_class] = [
                [env.reset(seed=7 + k)[0]] + [env.step(action)[0] for action in actions[k]] for k in range(2)
            ]
        finally:
            env.close()
    stock, ours = episodes.values()
    np.testing.assert_equal(ours, stock)
    assert not np.array_equal(ours[0][0]["pixels"]["image"], ours[1][0]["pixels"]["image"])


def test_episode_seeds_derive_from_the_seed_suite_task_and_episode():
    seeds = {episode_seed(7, suite, task, k) for suite in LIBERO_SUITES for task in range(10) for k in range(50)}
    assert len(seeds) == len(LIBERO_SUITES) * 10 * 50
    assert episode_seed(7, "libero_goal", 3, 4) == episode_seed(7, "libero_goal", 3, 4)
    assert episode_seed(7, "libero_goal", 3, 4) != episode_seed(8, "libero_goal", 3, 4)


def first_observations(config: CoTinyVLALiberoEnv, episodes: int) -> dict[int, list[tuple[dict, str]]]:
    """Per task, each episode's first observation (lerobot-eval's seeds) and the instruction it is told."""
    envs = make_env(config, n_envs=1, use_async_envs=False)
    first = {}
    try:
        for task_id, vector_env in envs[config.task].items():
            first[task_id] = []
            for episode in range(episodes):
                observation, _ = vector_env.reset(seed=[7 + episode])
                first[task_id].append((observation, vector_env.call("task_description")[0]))
    finally:
        for vector_env in envs[config.task].values():
            vector_env.close()
    return first


def test_swapped_init_states_start_a_task_in_the_other_tasks_scene_told_its_own_instruction():
    """`init_states_from`: libero_goal's plate task (8) started from the stove task's (1) init states and scene
    sees, pixel for pixel, what the stove task's own episode sees, and is told to put the bowl on the plate."""
    fields = {"task": "libero_goal", "task_ids": [8, 1]}
    own = first_observations(protocol_config(2, **fields), episodes=2)
    swapped = first_observations(protocol_config(2, init_states_from=[1, 8], **fields), episodes=2)
    for task_id, other in ((8, 1), (1, 8)):
        for episode in range(2):
            observation, instruction = swapped[task_id][episode]
            assert instruction == own[task_id][episode][1] != own[other][episode][1]
            for key, value in observation.items():
                np.testing.assert_array_equal(value, own[other][episode][0][key], err_msg=f"{task_id}, {key}")
    assert not np.array_equal(own[8][0][0][THIRD_PERSON_KEY], own[1][0][0][THIRD_PERSON_KEY])


def test_a_run_from_first_episode_k_starts_as_episode_k_of_a_run_from_0():
    """`first_episode=3`: the run's episodes 0 and 1 are the protocol's 3 and 4, pixel for pixel (init state and
    seed, here swapped as well), and their records say so."""
    fields = {"task": "libero_goal", "task_ids": [8], "init_states_from": [1]}
    from_zero = first_observations(protocol_config(2, **fields), episodes=5)[8]
    later = protocol_config(2, first_episode=3, **fields)
    from_three = first_observations(later, episodes=2)[8]
    for k, (observation, _) in enumerate(from_three):
        for key, value in observation.items():
            np.testing.assert_array_equal(value, from_zero[3 + k][0][key], err_msg=f"episode {k}, {key}")
    assert not np.array_equal(from_three[0][0][THIRD_PERSON_KEY], from_zero[0][0][THIRD_PERSON_KEY])
    (sub_env,) = later.vector_envs(n_envs=1)["libero_goal"][8].envs
    try:
        sub_env.reset(seed=7)
        outcome = sub_env.outcome(success=False)
    finally:
        sub_env.close()
    assert (outcome.episode, outcome.init_state, outcome.seed) == (3, 3, episode_seed(7, "libero_goal", 1, 3))


def test_first_episode_refuses_a_negative_index():
    with pytest.raises(InputError, match="^first_episode: expected an episode index of 0 or more, got -1"):
        CoTinyVLALiberoEnv(task="libero_goal", first_episode=-1)


@pytest.mark.parametrize(
    ("fields", "field"),
    [
        ({"task_ids": [8, 1], "init_states_from": [1]}, "init_states_from"),
        ({"task_ids": None, "init_states_from": [1]}, "init_states_from"),
        ({"task_ids": [8, 8], "init_states_from": [1, 2]}, "task_ids"),
    ],
)
def test_init_states_from_needs_one_other_task_per_task(fields, field):
    with pytest.raises(InputError, match=f"^{field}: "):
        CoTinyVLALiberoEnv(task="libero_goal", **fields)


def test_init_states_from_refuses_a_task_the_suite_lacks():
    config = protocol_config(2, task="libero_goal", task_ids=[8], init_states_from=[10])
    with pytest.raises(InputError, match="^init_states_from: libero_goal has tasks 0-9"):
        config.vector_envs(n_envs=1)


def run_lerobot_eval(folder: Path, out: Path, batch_size: int, n_episodes: int) -> None:
    command = [
        str(Path(sys.executable).with_name("lerobot-eval")),
        f"--config_path={CONFIGS / 'env' / 'libero_spatial.yaml'}",  # the paper's protocol, shortened below
        f"--policy.path={folder}",
        "--policy.device=cpu",
        "--env.task_ids=[0]",
        "--env.episode_length=9",
        "--env.observation_height=96",
        "--env.observation_width=96",
        f"--env.records_dir={out / 'records'}",
        f"--eval.n_episodes={n_episodes}",
        f"--eval.batch_size={batch_size}",
        f"--output_dir={out}",
    ]
    result = subprocess.run(
        command, capture_output=True, text=True, timeout=900, env=dict(os.environ, HF_HUB_OFFLINE="1")
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]


def test_lerobot_eval_records_each_episode_on_init_state_k_at_batch_sizes_1_and_3(libero_policy, tmp_path):
    *_, folder = libero_policy
    runs = {}
    for batch_size in (1, 3):
        out = tmp_path / f"batch{batch_size}"
        run_lerobot_eval(folder, out, batch_size, n_episodes=4)
        runs[batch_size] = out
    records = {b: {(r["task_id"], r["episode"]): r for r in read_records(out / "records")} for b, out in runs.items()}
    # Batch 3 runs two full batches: episodes 4 and 5 are recorded, and left out of eval_info.json.
    assert sorted(records[3]) == [(0, k) for k in range(6)] and sorted(records[1]) == [(0, k) for k in range(4)]
    for key, record in records[1].items():
        assert record["init_state"] == key[1] == records[3][key]["init_state"]
        assert record["seed"] == records[3][key]["seed"] == episode_seed(7, "libero_spatial", 0, key[1])
        assert record["steps"] == 9 and len(record["chunks"]) == 2  # chunks at steps 0 and 8
        assert [c["step"] for c in record["chunks"]] == [0, 8]
    # The two runs pair episode by episode, their init states checked: all 4 episodes pair, and a record
    # that claims another init state for one of them is refused (the outcomes, all failures of an
    # untrained policy, say nothing here; tests/test_report.py counts discordant pairs).
    paired = build_report([str(runs[1]), str(runs[3])], paired=(str(runs[1]), str(runs[3]))).paired
    assert paired.episodes == 4
    tampered = shutil.copytree(runs[3], tmp_path / "tampered")
    lines = [json.loads(line) for line in (tampered / "records" / "episodes.jsonl").read_text().splitlines()]
    same_seed, same_init_state = (
        r"init state \d+ seed (\d+) vs init state \d+ seed \1\)",
        r"init state (\d+) seed \d+ vs init state \1 ",
    )
    for field, message in (("init_state", same_seed), ("seed", same_init_state)):
        changed = [dict(line) for line in lines]
        changed[2][field] += 10
        (tampered / "records" / "episodes.jsonl").write_text("".join(json.dumps(line) + "\n" for line in changed))
        with pytest.raises(ValueError, match=rf"--paired: 1 episodes start from different scenes .*: {message}"):
            build_report([str(runs[1]), str(tampered)], paired=(str(runs[1]), str(tampered)))
    for out in runs.values():
        report = build_report([str(out)])  # joins every record to eval_info.json's success, or raises
        assert len(report.runs[0].records) == 4
        assert report.consistency and report.consistency[-1].chunks == 8
        video = out / "records" / records[1][(0, 0)]["video"]
        with av.open(str(video)) as container:
            assert container.streams.video[0].average_rate == 20
            assert sum(1 for _ in container.decode(video=0)) == 10  # the first observation and one per step


def test_closing_a_recording_runs_envs_stops_its_recorder_listening_for_chunks(tmp_path):
    """Each evaluation's recorder listens for the policy's chunks in this process while its envs run: each task's
    episodes get their chunks though lerobot-eval closes the task's envs before the next task's start, and after
    the run no later evaluation feeds it."""
    from lerobot.envs.utils import close_envs

    from lerobot_cotinyvla.policy.inference import records
    from tests.support.eval_outputs import chunk

    prepare_libero()
    listening = len(records._chunk_listeners)
    for run in range(2):
        config = protocol_config(2, task_ids=[0, 1], records_dir=str(tmp_path / f"records{run}"))
        envs = make_env(config, n_envs=1, use_async_envs=False)
        for env in envs["libero_spatial"].values():  # lerobot-eval: a task's rollout, then its envs closed
            env.reset(seed=[7])
            records.publish_chunk(0, chunk(0, "THINK"))  # what the policy publishes for env 0 of the batch
            for _ in range(2):
                env.step(np.zeros((1, 7), dtype=np.float32))
            env.close()
        close_envs(envs)
        assert len(records._chunk_listeners) == listening
        recorded = read_records(tmp_path / f"records{run}")
        assert [(r["task_id"], [c["think"] for c in r["chunks"]]) for r in recorded] == [(0, ["THINK"]), (1, ["THINK"])]


def test_records_refuse_sub_envs_in_worker_processes(tmp_path):
    """Records join the policy's chunks in lerobot-eval's process: a batch run in worker processes
    (`--eval.use_async_envs=true`) is refused with the flag to set, when LeRobot builds the envs."""
    config = protocol_config(2, records_dir=str(tmp_path / "records"))
    with pytest.raises(ValueError, match=r"records_dir: .* pass --eval.use_async_envs=false"):
        make_env(config, n_envs=2, use_async_envs=True)
    assert read_records(tmp_path / "records") == []


def test_processes_starting_side_by_side_each_find_the_assets_and_the_config(tmp_path, monkeypatch):
    """Two evaluations started at once (two lerobot-eval runs, a training's evaluation beside a recording)
    both set LIBERO up: neither may fail on the link or the config the other is writing."""
    import threading

    from lerobot_cotinyvla.envs import libero

    link = tmp_path / "cache" / "assets"
    monkeypatch.setattr(libero, "LIBERO_CACHE_ASSETS", link)
    monkeypatch.setenv("LIBERO_CONFIG_PATH", str(tmp_path / "config"))
    assets = Path(os.environ[libero.LIBERO_ASSETS_ENV]).resolve()
    barrier, errors = threading.Barrier(8), []

    def start() -> None:
        barrier.wait()
        try:
            libero.prepare_libero(assets)
        except OSError as error:
            errors.append(error)

    threads = [threading.Thread(target=start) for _ in range(8)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert errors == []
    assert link.resolve() == assets
    assert yaml.safe_load((tmp_path / "config" / "config.yaml").read_text())["assets"] == str(link)
    assert sorted(p.name for p in link.parent.iterdir()) == ["assets"]  # no stray temporary link left behind
