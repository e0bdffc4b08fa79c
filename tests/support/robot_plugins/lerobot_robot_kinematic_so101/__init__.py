"""A kinematic SO-101 for the tests, registered as `--robot.type=kinematic_so101` through LeRobot's third-party
robot plugins (a `lerobot_robot_*` distribution; the tests write its `.dist-info` beside this folder)."""

from .config_kinematic_so101 import SO101_MOTORS, KinematicSO101Config
from .kinematic_so101 import KinematicSO101, render_view

__all__ = ["SO101_MOTORS", "KinematicSO101", "KinematicSO101Config", "render_view"]
