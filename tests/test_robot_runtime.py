"""CoTinyVLA drives a robot the way LeRobot 0.7 runs policies on robots: `lerobot-rollout` with sync inference,
and with remote inference from LeRobot's policy server (`cotinyvla serve`) on localhost.

The robot is a kinematic SO-101 registered through LeRobot's third-party robot plugins
(`support/robot_plugins/lerobot_robot_kinematic_so101`); it records every observation and action it gets.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from lerobot.inference import ObservationSnapshot, PolicyRunner, SyncInferenceEngine
from lerobot.policies import make_pre_post_processors
from lerobot.policies.utils import prepare_observation_for_inference
from lerobot.processor import transition_to_prediction

from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.robot_run import check_robot_names, deployment_features
from tests.support.robot_plugins.lerobot_robot_kinematic_so101 import SO101_MOTORS, render_view
from tests.support.robot_runtime import (
    SEMANTICS,
    TASK,
    action_times,
    chunk_lines,
    plugin_environment,
    policy_server,
    robot_record,
    run_remote_rollout,
    run_rollout,
    so101_checkpoint,
)
from tests.support.tiny_datasets import SO101_CAMERAS, SO101_JOINT_NAMES

# LeRobot's remote rollout faults when a chunk's turnaround exceeds the chunk's 8 actions; this CPU takes
# up to a second or two per chunk, so the remote runs control at 2 Hz (4 s per chunk).
REMOTE_FPS = 2


@pytest.fixture(scope="module")
def so101(so101_trained, tmp_path_factory):
    """The checkpoint lerobot-train made of the tests' annotated SO-101 recording (PLAN/THINK in the loss),
    and an environment in which LeRobot finds the kinematic SO-101 plugin."""
    checkpoint, _ = so101_trained
    return checkpoint, plugin_environment(tmp_path_factory.mktemp("so101") / "site")


@pytest.fixture(scope="module")
def rollout(so101, tmp_path_factory):
    checkpoint, env = so101
    record = tmp_path_factory.mktemp("rollout") / "robot.jsonl"
    result = run_rollout(checkpoint, record, env, duration=10, flags=["--policy.predict_reasoning=true"])
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout + result.stderr, robot_record(record)


@pytest.fixture(scope="module")
def remote(so101, tmp_path_factory):
    """The port of `cotinyvla serve` on the checkpoint, and the file its output goes to."""
    checkpoint, env = so101
    log = tmp_path_factory.mktemp("server") / "server.log"
    with policy_server(checkpoint, log, env, fps=REMOTE_FPS) as port:
        yield port, log


def load(checkpoint, **overrides) -> tuple[CoTinyVLAPolicy, object, object]:
    """The checkpoint and its processors as LeRobot's rollout and policy server load them."""
    config = CoTinyVLAPolicy.config_class.from_pretrained(checkpoint)
    policy = CoTinyVLAPolicy.from_pretrained(checkpoint, config=dataclasses.replace(config, **overrides)).eval()
    preprocessor, postprocessor = make_pre_post_processors(
        policy.config,
        pretrained_path=str(checkpoint),
        preprocessor_overrides={"device_processor": {"device": "cpu"}, "rename_observations_processor": {}},
    )
    return policy, preprocessor, postprocessor


def robot_frame(observed: dict[str, float], state_names: list[str]) -> dict[str, np.ndarray]:
    """What LeRobot builds from the robot's observation: the state in ``state_names`` order, the two views."""
    frame = {"observation.state": np.array([observed[name] for name in state_names], dtype=np.float32)}
    pose = [observed[name] for name in SO101_JOINT_NAMES]
    for key in SO101_CAMERAS:
        frame[key] = render_view(key.rsplit(".", 1)[-1], pose, 64)
    return frame


def policy_chunk(checkpoint, observed: dict[str, float]) -> dict[str, torch.Tensor]:
    """Motor name -> its 8 commands in the first chunk the checkpoint computes on this robot observation,
    called as lerobot-rollout's sync engine calls it (processors reloaded with LeRobot's overrides), with
    the state and the actions in the checkpoint's own name order."""
    policy, preprocessor, postprocessor = load(checkpoint)
    frame = robot_frame(observed, policy.config.state_feature_names)
    with torch.inference_mode():
        batch = preprocessor(prepare_observation_for_inference(frame, torch.device("cpu"), TASK, "kinematic_so101"))
        chunk = torch.cat([postprocessor(policy.select_action(batch)) for _ in range(8)])
    return {name: chunk[:, i] for i, name in enumerate(policy.config.action_feature_names)}


def assert_robot_got_the_first_chunk(checkpoint, record: list[dict]) -> None:
    first_action = next(i for i, entry in enumerate(record) if "action" in entry)
    observed = record[first_action - 1]["observation"]  # what the first chunk was computed from
    sent = [entry["action"] for entry in record if "action" in entry][:8]
    expected = policy_chunk(checkpoint, observed)
    assert len({round(float(commands[0]), 3) for commands in expected.values()}) == len(SO101_MOTORS)  # a swap shows
    for name, commands in expected.items():
        torch.testing.assert_close(
            torch.tensor([action[name] for action in sent], dtype=torch.float64),
            commands.double(),
            atol=1e-3,
            rtol=1e-4,
        )


def test_rollout_logs_every_chunk_with_the_task_its_plan_was_conditioned_on(rollout):
    output, _ = rollout
    chunks = chunk_lines(output)
    assert len(chunks) >= 2, output[-3000:]
    assert [step for step, _, _ in chunks] == [8 * i for i in range(len(chunks))]  # one per 8-action chunk
    assert {instruction for _, _, instruction in chunks} == {repr(TASK)}


def test_rollout_sends_the_policys_chunk_to_the_motors_in_their_order(rollout, so101):
    _, record = rollout
    assert_robot_got_the_first_chunk(so101[0], record)


def test_rollout_gives_each_motor_its_own_command_on_a_robot_with_another_motor_order(so101, tmp_path):
    """lerobot-rollout orders the robot's motors as the checkpoint names them (`action_feature_names`)."""
    checkpoint, env = so101
    swapped = [SO101_MOTORS[2], SO101_MOTORS[1], SO101_MOTORS[0], *SO101_MOTORS[3:]]
    record = tmp_path / "robot.jsonl"
    result = run_rollout(checkpoint, record, env, duration=10, motors=swapped)
    assert result.returncode == 0, result.stderr[-3000:]
    assert len(action_times(record)) >= 8, result.stderr[-3000:]
    assert_robot_got_the_first_chunk(checkpoint, robot_record(record))


def test_a_robot_with_other_motor_names_is_refused_naming_them(so101):
    config = CoTinyVLAPolicy.config_class.from_pretrained(so101[0])
    renamed = ["joint1.pos", *SO101_JOINT_NAMES[1:]]
    with pytest.raises(InputError, match=r"^action: the robot has \['joint1.pos'.*missing \['shoulder_pan.pos'\], "):
        check_robot_names(config, SO101_JOINT_NAMES, renamed)
    with pytest.raises(InputError, match=r"^observation.state: .*not in the checkpoint \['joint1.pos'\]"):
        check_robot_names(config, renamed, SO101_JOINT_NAMES)


def test_the_policy_server_refuses_a_deployment_whose_state_names_are_in_another_order(so101):
    """A deployment declared by hand (`lerobot-policy-server --features=...`): the state names must be the
    checkpoint's, in its order, as the robot's must then be."""
    policy, preprocessor, postprocessor = load(so101[0])
    features, action = deployment_features(policy.config, SEMANTICS)
    swapped = [SO101_JOINT_NAMES[2], SO101_JOINT_NAMES[1], SO101_JOINT_NAMES[0], *SO101_JOINT_NAMES[3:]]
    features = [dataclasses.replace(f, names=swapped) if f.name == "observation.state" else f for f in features]
    with pytest.raises(InputError, match=r"^observation.state: the robot has \['elbow_flex.pos', .*another order"):
        PolicyRunner(
            policy, preprocessor, postprocessor, action_interval=1 / 30, features=features, action_feature=action
        )


def test_remote_rollout_refuses_a_robot_with_other_motor_names(remote, so101, tmp_path):
    """`cotinyvla serve` declares the checkpoint's motor names; LeRobot admits only a robot that has them."""
    port, log = remote
    record = tmp_path / "robot.jsonl"
    renamed = ["joint1", *SO101_MOTORS[1:]]
    result = run_remote_rollout(port, record, so101[1], actions=1, fps=REMOTE_FPS, motors=renamed)
    assert result.returncode not in (None, 0), log.read_text()[-3000:]
    assert "Robot action component names differ from the deployment contract" in result.stdout
    assert action_times(record) == []


def test_remote_rollout_drives_the_robot_from_cotinyvla_serve(remote, so101, tmp_path):
    port, log = remote
    record = tmp_path / "robot.jsonl"
    result = run_remote_rollout(port, record, so101[1], actions=24, fps=REMOTE_FPS)
    assert len(action_times(record)) >= 24, result.stdout[-3000:] + log.read_text()[-3000:]
    instructions = [instruction for _, _, instruction in chunk_lines(log.read_text())]
    assert instructions[:2] == [repr("warmup")] * 2  # LeRobot's warmup calls, before any robot
    assert len(instructions[2:]) >= 3 and set(instructions[2:]) == {repr(TASK)}


def test_sync_inference_shows_each_chunks_plan_and_think_keyed_as_lerobot_displays_them(so101):
    """LeRobot's sync engine returns the prediction with the action of the step that computed the chunk
    (what `--display_data` shows): language, "plan" and "subtask" (THINK), one string per env."""
    policy, preprocessor, postprocessor = load(so101[0], predict_reasoning=True)
    engine = SyncInferenceEngine(
        policy,
        preprocessor,
        postprocessor,
        dataset_features={},  # read by text queries only
        ordered_action_keys=SO101_JOINT_NAMES,
        task=TASK,
        device="cpu",
        robot_type="kinematic_so101",
    )
    observed = dict.fromkeys(SO101_JOINT_NAMES, 0.0) | {"gripper.pos": 50.0}
    steps = [engine.get_action(robot_frame(observed, SO101_JOINT_NAMES)) for _ in range(9)]
    with_prediction = [i for i, step in enumerate(steps) if not isinstance(step, torch.Tensor)]
    assert with_prediction == [0, 8]  # the two chunks' first actions
    chunks = policy.chunk_records[0]
    for step, chunk in zip((steps[0], steps[8]), chunks, strict=True):
        assert transition_to_prediction(step) == {"language": {"plan": [chunk.plan], "subtask": [chunk.think]}}
    assert chunks[0].plan and chunks[0].think.startswith("Phase: step")


def test_predicting_the_reasoning_leaves_the_actions_unchanged(so101):
    frame = robot_frame(dict.fromkeys(SO101_JOINT_NAMES, 10.0), SO101_JOINT_NAMES)
    outputs = []
    for predict_reasoning in (False, True):
        policy, preprocessor, _ = load(so101[0], predict_reasoning=predict_reasoning)
        batch = preprocessor(prepare_observation_for_inference(dict(frame), torch.device("cpu"), TASK, ""))
        outputs.append(policy.predict_action_chunk(batch))
    bare, predicted = outputs
    assert isinstance(bare, torch.Tensor) and set(predicted["prediction"]["language"]) == {"plan", "subtask"}
    torch.testing.assert_close(predicted["action"], bare, rtol=0, atol=0)


def test_the_policy_server_keeps_a_sessions_frame_history_and_reset_clears_it(tiny_backbone, tmp_path):
    """The paper's 8 frames per view (which LeRobot's default chunk contract refuses): each chunk request
    joins the history of its session, and a new session starts from none."""
    checkpoint = so101_checkpoint(tmp_path / "checkpoint", tiny_backbone, frames_per_view=8)
    policy, preprocessor, postprocessor = load(checkpoint)
    features, action = deployment_features(policy.config, SEMANTICS)
    runner = PolicyRunner(
        policy, preprocessor, postprocessor, action_interval=1 / 30, features=features, action_feature=action
    )

    def request(positions: float) -> torch.Tensor:
        frame = robot_frame(dict.fromkeys(SO101_JOINT_NAMES, positions), SO101_JOINT_NAMES)
        return runner.predict(ObservationSnapshot(frame, 0.0, TASK)).canonical_actions

    alone = request(30.0)
    runner.reset()
    request(-30.0)
    after_another = request(30.0)
    runner.reset()
    assert not torch.allclose(after_another, alone, atol=1e-4)
    torch.testing.assert_close(request(30.0), alone)


def test_chunk_serving_refuses_a_checkpoint_whose_rows_span_several_control_steps(make_config):
    """A policy server plays one chunk row per action; only select_action holds a 10 fps row for two 20 Hz steps."""
    policy = CoTinyVLAPolicy(make_config(dataset_fps=10, env_fps=20, frame_stride=2))
    with pytest.raises(InputError, match=r"^dataset_fps=10: each chunk row is held for 2 control steps"):
        policy.chunk_inference_spec()
