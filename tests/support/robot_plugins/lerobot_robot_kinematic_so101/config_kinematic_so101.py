"""The kinematic SO-101's `--robot.*` flags."""

from dataclasses import dataclass, field

from lerobot.robots.config import RobotConfig

# SO-101's motors in its bus order (lerobot.robots.so_follower): joints in degrees, the gripper 0-100.
SO101_MOTORS = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]


@RobotConfig.register_subclass("kinematic_so101")
@dataclass(kw_only=True)
class KinematicSO101Config(RobotConfig):
    """motors: names in the order the robot reports and takes them (`<motor>.pos` features).
    record_path: a JSON-lines file the robot appends every observation and action to, with its wall time.
    max_step: the most a motor moves per action (degrees, or gripper units), as a position servo's speed limit.
    """

    motors: list[str] = field(default_factory=lambda: list(SO101_MOTORS))
    image_size: int = 64
    record_path: str | None = None
    max_step: float = 5.0
