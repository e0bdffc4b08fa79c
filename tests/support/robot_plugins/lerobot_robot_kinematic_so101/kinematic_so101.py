"""An SO-101 without hardware: each action moves the motors toward the commanded positions (at most
`max_step` per action), and two synthetic cameras, `front` and `wrist`, draw the arm's pose.

Every observation and action is appended to `record_path`, by motor name in the robot's order, so a test in
another process can check which motor got which command, and when.
"""

from __future__ import annotations

import json
import time

import numpy as np
from lerobot.robots.robot import Robot

from .config_kinematic_so101 import SO101_MOTORS, KinematicSO101Config

VIEWS = ("front", "wrist")


def render_view(view: str, positions: list[float], image_size: int) -> np.ndarray:
    """(H, W, 3) uint8: a square whose place follows the first two motors and whose shade follows the last
    one, on a background that tells the views apart. A pure function of the positions."""
    image = np.full((image_size, image_size, 3), 40 if view == "front" else 160, dtype=np.uint8)
    side = image_size // 4
    x = int(np.clip((positions[0] + 90) / 180, 0, 1) * (image_size - side))
    y = int(np.clip((positions[1] + 90) / 180, 0, 1) * (image_size - side))
    image[y : y + side, x : x + side] = (255, int(np.clip(positions[-1], 0, 100) * 2.55), 0)
    return image


class KinematicSO101(Robot):
    config_class = KinematicSO101Config
    name = "kinematic_so101"
    # A position servo keeps its last target: LeRobot's remote rollout holds the arm by resending it.
    supports_position_hold = True

    def __init__(self, config: KinematicSO101Config):
        super().__init__(config)
        self.config = config
        self.positions = np.zeros(len(config.motors))
        self.positions[-1] = 50.0  # gripper half open
        self.connected = False
        self.record = None

    @property
    def observation_features(self) -> dict:
        size = self.config.image_size
        return {**self.action_features, **{view: (size, size, 3) for view in VIEWS}}

    @property
    def action_features(self) -> dict:
        return {f"{motor}.pos": float for motor in self.config.motors}

    @property
    def is_connected(self) -> bool:
        return self.connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        if self.config.record_path:
            self.record = open(self.config.record_path, "a", buffering=1)  # noqa: SIM115  (closed on disconnect)
        self.connected = True

    def calibrate(self) -> None:
        pass

    def configure(self) -> None:
        pass

    def get_observation(self) -> dict:
        positions = self.positions.tolist()
        observation = {f"{motor}.pos": value for motor, value in zip(self.config.motors, positions, strict=True)}
        self.write({"observation": observation})
        return observation | {view: render_view(view, self.pose(), self.config.image_size) for view in VIEWS}

    def pose(self) -> list[float]:
        """The positions in SO-101's motor order, whatever order this robot reports them in: what the cameras see."""
        by_name = dict(zip(self.config.motors, self.positions.tolist(), strict=True))
        return [by_name.get(motor, 0.0) for motor in SO101_MOTORS]

    def send_action(self, action: dict) -> dict:
        target = np.array([action[f"{motor}.pos"] for motor in self.config.motors])
        self.write({"action": {f"{motor}.pos": action[f"{motor}.pos"] for motor in self.config.motors}})
        step = np.clip(target - self.positions, -self.config.max_step, self.config.max_step)
        self.positions = self.positions + step
        return action

    def write(self, entry: dict) -> None:
        if self.record is not None:
            self.record.write(json.dumps({"time": time.time(), **entry}) + "\n")

    def disconnect(self) -> None:
        if self.record is not None:
            self.record.close()
            self.record = None
        self.connected = False
