"""A CoTinyVLA checkpoint shaped for an SO-101 and the kinematic SO-101 plugin, driven by LeRobot's own
`lerobot-rollout`: sync inference, and remote inference from LeRobot's policy server (`cotinyvla serve`) on
localhost over Zenoh; and the robot's waits.

`benchmarks/robot_waits_cpu.py` measures with these too, so the test and the benchmark run one path.
"""

from __future__ import annotations

import itertools
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors
from tests.support.robot_plugins.lerobot_robot_kinematic_so101 import SO101_MOTORS
from tests.support.tiny_datasets import SO101_CAMERAS, SO101_JOINT_NAMES

# The robot's processes import the plugin as an installed `lerobot_robot_*` package: from this folder.
PLUGINS = Path(__file__).parent / "robot_plugins"
BIN = Path(sys.executable).parent
FPS = 30
TASK = "pick up the red cube and place it in the box"
# The remote deployment and its robot/action convention, which the robot's rollout repeats.
DEPLOYMENT, SEMANTICS = "so101", "kinematic_so101/joint_positions"
# `log_chunk`'s line: "chunk at step S (X s): instruction '...' | PLAN '...' | THINK '...'"
CHUNK_LINE = re.compile(r"chunk at step (\d+) \(([\d.]+) s\): instruction (.*?) \| PLAN")


def so101_checkpoint(folder: Path, backbone: Path, frames_per_view: int = 1, image_size: int = 64) -> Path:
    """A tiny CoTinyVLA for an SO-101 (6 joints in degrees with the gripper 0-100, `front` / `wrist` cameras at
    30 fps), saved with its processors and the dataset's motor names, as lerobot-train leaves a checkpoint.

    One frame per view by default: the tests' rollouts then take a few chunks in seconds on a busy CPU (with
    the paper's 8, every control step feeds a frame pair into the next chunk's stream)."""
    features = {key: PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size)) for key in SO101_CAMERAS}
    features["observation.state"] = PolicyFeature(FeatureType.STATE, (6,))
    config = CoTinyVLAConfig(
        backbone=str(backbone),
        device="cpu",
        push_to_hub=False,
        input_features=features,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (6,))},
        third_person_camera=SO101_CAMERAS[0],
        wrist_camera=SO101_CAMERAS[1],
        image_size=image_size,
        frames_per_view=frames_per_view,
        env_fps=FPS,
        proprio_hidden_dim=32,
        action_head_hidden_dim=32,
        max_plan_tokens=8,
        max_think_tokens=8,
        max_think_slot_tokens=2,
    )
    config.set_dataset_feature_metadata(
        {"observation.state": {"names": SO101_JOINT_NAMES}, "action": {"names": SO101_JOINT_NAMES}}
    )
    spread = torch.tensor([90.0, 90.0, 90.0, 90.0, 90.0, 50.0])
    middle = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0, 50.0])
    stats = {
        "observation.state": {"mean": middle, "std": spread / 2},
        "action": {"min": middle - spread, "max": middle + spread},
    }
    torch.manual_seed(0)
    policy = CoTinyVLAPolicy(config).eval()
    preprocessor, postprocessor = make_cotinyvla_pre_post_processors(config, stats)
    for part in (policy, preprocessor, postprocessor):
        part.save_pretrained(folder)
    return folder


def plugin_environment(site: Path) -> dict[str, str]:
    """The environment of a process in which LeRobot's `register_third_party_plugins` finds the kinematic
    SO-101: it imports each distribution named `lerobot_robot_*`, so its `.dist-info` goes on the path."""
    info = site / "lerobot_robot_kinematic_so101-0.1.dist-info"
    info.mkdir(parents=True, exist_ok=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lerobot_robot_kinematic_so101\nVersion: 0.1\n")
    inherited = [str(Path(p).resolve()) for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    paths = [str(site), str(PLUGINS), *inherited]  # absolute: the runs work in their own folders
    return {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in paths if p), "HF_HUB_OFFLINE": "1"}


def robot_flags(record: Path, motors: list[str] = SO101_MOTORS) -> list[str]:
    return ["--robot.type=kinematic_so101", f"--robot.record_path={record}", f"--robot.motors=[{','.join(motors)}]"]


def run_rollout(
    checkpoint: Path,
    record: Path,
    env: dict,
    *,
    duration: float,
    fps: float = FPS,
    motors=SO101_MOTORS,
    task=TASK,
    flags=(),
) -> subprocess.CompletedProcess:
    """LeRobot's `lerobot-rollout` (base strategy, sync inference) for ``duration`` seconds of control."""
    command = [
        str(BIN / "lerobot-rollout"),
        "--strategy.type=base",
        f"--policy.path={checkpoint}",
        *robot_flags(record, motors),
        f"--task={task}",
        f"--duration={duration}",
        f"--fps={fps}",
        "--return_to_initial_position=false",
        *flags,
    ]
    return subprocess.run(command, env=env, cwd=record.parent, capture_output=True, text=True, timeout=600)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


@contextmanager
def policy_server(checkpoint: Path, log: Path, env: dict, *, fps: float) -> Iterator[int]:
    """`cotinyvla serve` (LeRobot's policy server) on localhost while the block runs; yields its port once
    the deployment is warmed and listens. Its output goes to ``log``: a pipe read only at the end fills up,
    and a server blocked on its log computes no chunks."""
    port = free_port()
    command = [
        str(BIN / "cotinyvla"), "serve", f"--model.repo_or_path={checkpoint}", "--model.device=cpu",
        f"--deployment={DEPLOYMENT}", f"--semantics={SEMANTICS}", f"--zenoh.listen_endpoints=[tcp/127.0.0.1:{port}]",
        f"--execution.action_fps={fps}",
    ]  # fmt: skip
    with log.open("w") as output:
        server = subprocess.Popen(command, env=env, cwd=log.parent, stdout=output, stderr=subprocess.STDOUT)
        try:
            wait_for_port(port, server, log, timeout=300)
            yield port
        finally:
            stop(server)


def run_remote_rollout(
    port: int, record: Path, env: dict, *, actions: int, fps: float, motors=SO101_MOTORS, timeout: float = 300
) -> subprocess.CompletedProcess:
    """`lerobot-rollout --inference.type=remote` on the policy server at ``port`` until the robot has taken
    ``actions`` actions (then interrupted, as an operator does) or the rollout ends by itself."""
    command = [
        str(BIN / "lerobot-rollout"), "--strategy.type=base", "--inference.type=remote",
        f"--inference.endpoint=tcp/127.0.0.1:{port}", f"--inference.deployment={DEPLOYMENT}",
        f"--inference.semantics={SEMANTICS}", *robot_flags(record, motors), f"--task={TASK}", f"--fps={fps}",
        "--return_to_initial_position=false",
    ]  # fmt: skip
    log = record.with_suffix(".rollout.log")
    with log.open("w") as output:
        rollout = subprocess.Popen(command, env=env, cwd=record.parent, stdout=output, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + timeout
        while len(action_times(record)) < actions and rollout.poll() is None and time.monotonic() < deadline:
            time.sleep(0.2)
        returncode = rollout.poll()
        stop(rollout)
    return subprocess.CompletedProcess(command, returncode, stdout=log.read_text(), stderr="")


def stop(process: subprocess.Popen) -> None:
    """Interrupt ``process`` (SIGINT, as Ctrl-C does) and wait for it; killed if it does not exit in 30 s."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def wait_for_port(port: int, process: subprocess.Popen, log: Path, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the server exited ({process.returncode}): {log.read_text()[-3000:]}")
        with socket.socket() as probe:
            if probe.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listens on port {port} after {timeout} s")


def robot_record(record: Path) -> list[dict]:
    return [json.loads(line) for line in record.read_text().splitlines()] if record.is_file() else []


def action_times(record: Path) -> list[float]:
    return [entry["time"] for entry in robot_record(record) if "action" in entry]


def chunk_lines(output: str) -> list[tuple[int, float, str]]:
    """(step, seconds, instruction) of every chunk the policy logged."""
    return [(int(step), float(seconds), instruction) for step, seconds, instruction in CHUNK_LINE.findall(output)]


def robot_waits(times: list[float], fps: float = FPS) -> list[float]:
    """The robot's idle time before each action after its first: how much later than one control period
    after the previous action it came (0 when on time). Summed per chunk, this is what the robot waited
    for the policy; the wait for the very first action (loading, the PLAN) is not among them."""
    return [max(0.0, later - earlier - 1 / fps) for earlier, later in itertools.pairwise(times)]


def wait_summary(waits: list[float], chunk_seconds: list[float], chunk: int = 8) -> dict:
    """Medians over the chunks after the first: seconds per chunk, and the robot's idle seconds per chunk."""
    per_chunk = [sum(waits[i : i + chunk]) for i in range(0, len(waits) - chunk + 1, chunk)]
    return {
        "chunks": len(chunk_seconds),
        "chunk_median_s": statistics.median(chunk_seconds[1:]) if len(chunk_seconds) > 1 else None,
        "idle_per_chunk_median_s": statistics.median(per_chunk) if per_chunk else None,
        "idle_total_s": sum(waits),
        "actions": len(waits) + 1,
    }
