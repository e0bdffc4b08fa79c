"""What a CoTinyVLA run on a robot adds to LeRobot's `lerobot-rollout` and async-inference policy server.

LeRobot maps the policy's state and action tensors to a robot's motors by position: lerobot-rollout in the
order of the robot's features (when the checkpoint's `action_feature_names` differ it warns and goes on),
the robot client in the order of `robot.action_features`. A robot whose motors are named or ordered
otherwise than the training dataset's would give each motor another one's command, so a CoTinyVLA run
refuses it, naming the field and what the robot has. And a robot's operator sees what the policy reasons:
every chunk's instruction, PLAN and THINK go to the log, with the seconds the chunk took.

Both are hooked into LeRobot's own code, none of which is copied: lerobot-rollout builds its inference
engine through `lerobot.rollout.context.create_inference_engine`, which `guard_rollout` (run when the
plugin is imported, as lerobot-rollout does before it parses its flags) wraps with the check; `serve`
(`cotinyvla serve`) runs LeRobot's `serve` with `cotinyvla` among the server's allowed policies and the
check after the server loads a policy.
"""

from __future__ import annotations

import logging
from collections.abc import Callable

from lerobot.utils.constants import ACTION, OBS_STATE

from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig
from lerobot_cotinyvla.policy.inference.records import ChunkRecord, listen_to_chunks

POLICY_TYPE = "cotinyvla"
logger = logging.getLogger("lerobot_cotinyvla.robot")
_stop_logging_chunks: Callable[[], None] | None = None


def check_robot_names(config: CoTinyVLAConfig, state_names: list[str] | None, action_names: list[str] | None) -> None:
    """Raise unless the robot's state and action names are the checkpoint's, in the same order.

    A checkpoint saved without names (before 0.2.1), or a side the robot does not report, is not checked.
    """
    for name, expected, found in (
        (ACTION, config.action_feature_names, action_names),
        (OBS_STATE, config.state_feature_names, state_names),
    ):
        if expected is None or found is None or list(found) == list(expected):
            continue
        if sorted(found) == sorted(expected):
            difference = "the same names in another order"
        else:
            missing = [n for n in expected if n not in found]
            unknown = [n for n in found if n not in expected]
            difference = f"missing {missing}, not in the checkpoint {unknown}"
        raise InputError(
            f"{name}: the robot has {list(found)}, the checkpoint was trained on {list(expected)} ({difference}); "
            "LeRobot maps the tensors to motors by position: give the robot the dataset's motor names and order"
        )


def log_chunk(env_index: int, record: ChunkRecord) -> None:
    logger.info(
        "chunk at step %d (%.3f s): instruction %r | PLAN %r | THINK %r",
        record.step,
        record.seconds,
        record.instruction,
        record.plan,
        record.think,
    )


def log_chunks() -> None:
    """Log every chunk this process computes from now on (once, however often it is called)."""
    global _stop_logging_chunks
    if _stop_logging_chunks is None:
        _stop_logging_chunks = listen_to_chunks(log_chunk)


def guard_rollout() -> None:
    """Make lerobot-rollout check the robot's names and log the chunks when the policy is CoTinyVLA."""
    from lerobot.rollout import context

    build_engine = context.create_inference_engine
    if getattr(build_engine, "checks_cotinyvla_robot", False):
        return

    def create_inference_engine(config, *, policy, dataset_features: dict, **kwargs):
        if isinstance(policy.config, CoTinyVLAConfig):
            state_names = dataset_features.get(OBS_STATE, {}).get("names")
            check_robot_names(policy.config, state_names, dataset_features[ACTION]["names"])
            log_chunks()
        return build_engine(config, policy=policy, dataset_features=dataset_features, **kwargs)

    create_inference_engine.checks_cotinyvla_robot = True
    context.create_inference_engine = create_inference_engine


def serve(config) -> None:
    """Run LeRobot's policy server (`lerobot.async_inference.policy_server.serve`) with CoTinyVLA allowed.

    The server refuses policy types outside its `SUPPORTED_POLICIES` list and never imports plugins: this
    imports them, adds `cotinyvla` to that list (the one object the server reads), and has the server
    check a robot client's state names once it has loaded a CoTinyVLA checkpoint.
    """
    from lerobot.async_inference import constants, policy_server
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    if POLICY_TYPE not in constants.SUPPORTED_POLICIES:
        constants.SUPPORTED_POLICIES.append(POLICY_TYPE)

    class CheckingPolicyServer(policy_server.PolicyServer):
        def SendPolicyInstructions(self, request, context):  # noqa: N802  (gRPC's method name)
            reply = super().SendPolicyInstructions(request, context)
            if self.policy is not None and isinstance(self.policy.config, CoTinyVLAConfig):
                # The client sends its observation features only; its actions follow `action_features`.
                check_robot_names(self.policy.config, self.lerobot_features.get(OBS_STATE, {}).get("names"), None)
            return reply

    policy_server.PolicyServer = CheckingPolicyServer
    log_chunks()
    policy_server.serve(config)
