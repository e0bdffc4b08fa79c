"""A CoTinyVLA checkpoint shaped for an SO-101 and the kinematic SO-101 plugin, driven by LeRobot's own
`lerobot-rollout` and async inference (`cotinyvla serve` + LeRobot's robot client), and the robot's waits.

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
from pathlib import Path

import torch
from lerobot.configs import FeatureType, PolicyFeature

from lerobot_cotinyvla.policy.configuration_cotinyvla import CoTinyVLAConfig
from lerobot_cotinyvla.policy.modeling_cotinyvla import CoTinyVLAPolicy
from lerobot_cotinyvla.policy.processor_cotinyvla import make_cotinyvla_pre_post_processors

TESTS = Path(__file__).parent
PLUGINS = TESTS / "robot_plugins"
sys.path.insert(0, str(PLUGINS))

from lerobot_robot_kinematic_so101 import SO101_MOTORS, render_view  # noqa: E402, F401  (the tests' too)

BIN = Path(sys.executable).parent
FPS = 30
CAMERAS = ("observation.images.front", "observation.images.wrist")
MOTOR_NAMES = [f"{motor}.pos" for motor in SO101_MOTORS]
TASK = "pick up the red cube and place it in the box"
# `log_chunk`'s line: "chunk at step S (X s): instruction '...' | PLAN '...' | THINK '...'"
CHUNK_LINE = re.compile(r"chunk at step (\d+) \(([\d.]+) s\): instruction (.*?) \| PLAN")


def so101_checkpoint(folder: Path, backbone: Path, frames_per_view: int = 1, image_size: int = 64) -> Path:
    """A tiny CoTinyVLA for an SO-101 (6 joints in degrees with the gripper 0-100, `front` / `wrist` cameras at
    30 fps), saved with its processors and the dataset's motor names, as lerobot-train leaves a checkpoint.

    One frame per view by default: the tests' rollouts then take a few chunks in seconds on a busy CPU (with
    the paper's 8, every control step feeds a frame pair into the next chunk's stream)."""
    features = {key: PolicyFeature(FeatureType.VISUAL, (3, image_size, image_size)) for key in CAMERAS}
    features["observation.state"] = PolicyFeature(FeatureType.STATE, (6,))
    config = CoTinyVLAConfig(
        backbone=str(backbone),
        device="cpu",
        push_to_hub=False,
        input_features=features,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (6,))},
        third_person_camera=CAMERAS[0],
        wrist_camera=CAMERAS[1],
        image_size=image_size,
        frames_per_view=frames_per_view,
        env_fps=FPS,
        proprio_hidden_dim=32,
        action_head_hidden_dim=32,
        max_plan_tokens=8,
        max_think_tokens=8,
        max_think_slot_tokens=2,
    )
    config.set_dataset_feature_metadata({"observation.state": {"names": MOTOR_NAMES}, "action": {"names": MOTOR_NAMES}})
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


def run_rollout(checkpoint: Path, record: Path, env: dict, *, duration: float, motors=SO101_MOTORS, task=TASK):
    """LeRobot's `lerobot-rollout` (base strategy, sync inference) for ``duration`` seconds of control."""
    command = [
        str(BIN / "lerobot-rollout"),
        "--strategy.type=base",
        f"--policy.path={checkpoint}",
        *robot_flags(record, motors),
        f"--task={task}",
        f"--duration={duration}",
        f"--fps={FPS}",
        "--return_to_initial_position=false",
    ]
    return subprocess.run(command, env=env, cwd=record.parent, capture_output=True, text=True, timeout=600)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def run_async(checkpoint: Path, record: Path, env: dict, *, actions: int, timeout: float = 300) -> tuple[str, str]:
    """`cotinyvla serve` and LeRobot's robot client on localhost until the robot has taken ``actions``
    actions; returns the server's and the client's output.

    Their output goes to files: a pipe read only at the end fills up, and a server blocked on its log
    computes no chunks."""
    port = free_port()
    cwd = record.parent  # both write LeRobot's logs/ folder into their working directory
    server_log, client_log = cwd / "server.log", cwd / "client.log"
    with server_log.open("w") as server_out, client_log.open("w") as client_out:
        server = subprocess.Popen(
            [str(BIN / "python"), "-m", "lerobot_cotinyvla.cli", "serve", f"--port={port}", f"--fps={FPS}"],
            env=env, cwd=cwd, stdout=server_out, stderr=subprocess.STDOUT,
        )  # fmt: skip
        client = None
        try:
            wait_for_port(port, server, server_log, timeout=120)
            client = subprocess.Popen(
                [
                    str(BIN / "python"), "-m", "lerobot.async_inference.robot_client",
                    *robot_flags(record), f"--task={TASK}", f"--server_address=127.0.0.1:{port}",
                    "--policy_type=cotinyvla", f"--pretrained_name_or_path={checkpoint}", "--policy_device=cpu",
                    "--actions_per_chunk=8", "--chunk_size_threshold=0.5", f"--fps={FPS}",
                    "--aggregate_fn_name=latest_only",
                ],
                env=env, cwd=cwd, stdout=client_out, stderr=subprocess.STDOUT,
            )  # fmt: skip
            deadline = time.monotonic() + timeout
            while len(action_times(record)) < actions and client.poll() is None and time.monotonic() < deadline:
                time.sleep(0.2)
        finally:
            for process in (client, server):
                if process is not None and process.poll() is None:
                    process.send_signal(signal.SIGINT)
                    try:
                        process.wait(timeout=30)
                    except subprocess.TimeoutExpired:
                        process.kill()
                        process.wait()
    return server_log.read_text(), client_log.read_text()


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
