"""CoTinyVLA drives a robot the way LeRobot 0.6.1 runs policies on robots: `lerobot-rollout`, and async
inference through `cotinyvla serve` (LeRobot's policy server) and LeRobot's robot client on localhost.

The robot is a kinematic SO-101 registered through LeRobot's third-party robot plugins
(`robot_plugins/lerobot_robot_kinematic_so101`); it records every observation and action it gets.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lerobot.policies import make_pre_post_processors
from lerobot.policies.utils import prepare_observation_for_inference
from robot_runtime import (
    CAMERAS,
    MOTOR_NAMES,
    SO101_MOTORS,
    TASK,
    action_times,
    chunk_lines,
    plugin_environment,
    render_view,
    robot_record,
    run_async,
    run_rollout,
)

from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.robot_run import check_robot_names

pytest.importorskip("grpc", reason="LeRobot's async inference needs grpcio (lerobot[async])")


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
    result = run_rollout(checkpoint, record, env, duration=6)
    assert result.returncode == 0, result.stderr[-3000:]
    return result.stdout + result.stderr, robot_record(record)


def policy_chunk(checkpoint, observed: dict[str, float]) -> dict[str, torch.Tensor]:
    """Motor name -> its 8 commands in the first chunk the checkpoint computes on this robot observation,
    called as lerobot-rollout's sync engine calls it (processors reloaded with LeRobot's overrides), with
    the state and the actions in the checkpoint's own name order."""
    policy = CoTinyVLAPolicy.from_pretrained(checkpoint).eval()
    preprocessor, postprocessor = make_pre_post_processors(
        policy.config,
        pretrained_path=str(checkpoint),
        preprocessor_overrides={"device_processor": {"device": "cpu"}, "rename_observations_processor": {}},
    )
    state = [observed[name] for name in policy.config.state_feature_names]
    frame = {"observation.state": np.array(state, dtype=np.float32)}
    pose = [observed[name] for name in MOTOR_NAMES]
    for key in CAMERAS:
        frame[key] = render_view(key.rsplit(".", 1)[-1], pose, 64)
    with torch.inference_mode():
        batch = preprocessor(prepare_observation_for_inference(frame, torch.device("cpu"), TASK, "kinematic_so101"))
        chunk = torch.cat([postprocessor(policy.select_action(batch)) for _ in range(8)])
    return {name: chunk[:, i] for i, name in enumerate(policy.config.action_feature_names)}


def test_rollout_logs_every_chunk_with_the_task_its_plan_was_conditioned_on(rollout):
    output, _ = rollout
    chunks = chunk_lines(output)
    assert len(chunks) >= 2, output[-3000:]
    assert [step for step, _, _ in chunks] == [8 * i for i in range(len(chunks))]  # one per 8-action chunk
    assert {instruction for _, _, instruction in chunks} == {repr(TASK)}


def test_rollout_sends_the_policys_chunk_to_the_motors_in_their_order(rollout, so101):
    _, record = rollout
    first_action = next(i for i, entry in enumerate(record) if "action" in entry)
    observed = record[first_action - 1]["observation"]  # what the first chunk was computed from
    sent = [entry["action"] for entry in record if "action" in entry][:8]
    expected = policy_chunk(so101[0], observed)
    assert len({round(float(commands[0]), 3) for commands in expected.values()}) == len(SO101_MOTORS)  # a swap shows
    for name, commands in expected.items():
        torch.testing.assert_close(
            torch.tensor([action[name] for action in sent], dtype=torch.float64),
            commands.double(),
            atol=1e-3,
            rtol=1e-4,
        )


def test_rollout_refuses_a_robot_whose_motors_are_in_another_order(so101, tmp_path):
    checkpoint, env = so101
    swapped = [SO101_MOTORS[2], SO101_MOTORS[1], SO101_MOTORS[0], *SO101_MOTORS[3:]]
    record = tmp_path / "robot.jsonl"
    result = run_rollout(checkpoint, record, env, duration=2, motors=swapped)
    assert result.returncode != 0
    assert "InputError: action: the robot has ['elbow_flex.pos', 'shoulder_lift.pos', 'shoulder_pan.pos'" in (
        result.stderr
    )
    assert "(the same names in another order)" in result.stderr
    assert action_times(record) == []


def test_a_robot_with_other_motor_names_is_refused_naming_them(so101):
    config = CoTinyVLAPolicy.config_class.from_pretrained(so101[0])
    renamed = ["joint1.pos", *MOTOR_NAMES[1:]]
    with pytest.raises(InputError, match=r"^action: the robot has \['joint1.pos'.*missing \['shoulder_pan.pos'\], "):
        check_robot_names(config, MOTOR_NAMES, renamed)
    with pytest.raises(InputError, match=r"^observation.state: .*not in the checkpoint \['joint1.pos'\]"):
        check_robot_names(config, renamed, MOTOR_NAMES)


def test_async_inference_drives_the_robot_through_cotinyvla_serve(so101, tmp_path):
    checkpoint, env = so101
    record = tmp_path / "robot.jsonl"
    server_output, client_output = run_async(checkpoint, record, env, actions=24)
    assert len(action_times(record)) >= 24, client_output[-3000:] + server_output[-3000:]
    chunks = chunk_lines(server_output)
    assert len(chunks) >= 3
    assert {instruction for _, _, instruction in chunks} == {repr(TASK)}
