"""Robot profiles: what the teachers need to know about a robot, keyed by LeRobot's `robot_type`.

A profile says which `observation.state` entries give the gripper's opening and in what units, the
opening at or above which the gripper is OPEN and at or below which it is CLOSED (between the two:
PARTIALLY_CLOSED, a grip in motion or around a wide object), and the action layout. The teachers
read the gripper through it (the rule teacher's grasp cycles, the HTTP teacher's hint and prompt)
instead of guessing the robot from the state's length.

`profile_for_dataset` takes the profile from `meta/info.json`'s `robot_type` (or `--robot-type`),
with the gripper fields replaced by `--gripper-index` / `--gripper-open-at` / `--gripper-closed-at`
where given; a robot with no profile needs all three.

SO-100 / SO-101 (`lerobot.robots.so_follower`): the gripper motor is normalised `RANGE_0_100`, linear
over the range recorded at calibration, where the user moves it from jaws touching (range_min: 0)
to fully open (range_max: 100), drive_mode 0. The follower limits the gripper to half its torque
(`Max_Torque_Limit` 500), so on an object the jaws stall at the object's width, a few percent above
0 for a small part, and teleoperators open the jaws only as far as the object needs, rarely to 100.
CLOSED is therefore 10 or less (jaws on each other or on a part thinner than a tenth of the travel)
and OPEN 30 or more (a third of the travel clears the bricks and cubes an SO-101 picks); a grip
between the two, such as one around a wide object, is PARTIALLY_CLOSED, as on the Panda.

LeKiwi (`lerobot.robots.lekiwi`): its arm is the SO follower's, so its gripper reads and is thresholded
as an SO-101's. In LeRobot 0.7.1 `LeKiwi.__init__` builds the same six STS3215 motors with ids 1-6, named
with an `arm_` prefix, the gripper `RANGE_0_100` and the joints in degrees (`LeKiwiConfig.use_degrees`
defaults to True, as `SOFollowerRobotConfig`'s); `LeKiwi.calibrate` records them as `SOFollower.calibrate`
does (`record_calibration("position", full_turn_motors=[wrist_roll])`, no motor inverted). It does not
cap the gripper's torque, which changes how hard the jaws squeeze, not where they stop on a part. The
state and the action are the arm's six positions, then the base's velocities `x.vel`, `y.vel` (m/s)
and `theta.vel` (deg/s) (`LeKiwi._state_ft`, the same in `LeKiwiClient._state_ft`). `lerobot-record`
writes the robot's `robot_type` into the dataset: `lekiwi_client` for `LeKiwiClient`, the laptop side
LeKiwi's docs record with (its `robot_type` is its config's type), `lekiwi` for the robot class itself.

Koch (`koch_follower`) has no profile. LeRobot 0.7.1 gives its layout (the SO follower's motor names,
the gripper last and `RANGE_0_100`, the joints `RANGE_M100_100` unless `use_degrees`) but not which end
of the gripper's range is closed: `record_calibration` takes range_min as the lowest encoder position
met while the user sweeps the joint, and on the Koch's Dynamixel gripper nothing in LeRobot says which
way the jaws then point. A Koch dataset is annotated with the three `GRIPPER_FLAGS`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.reasoning import GripperState

# Inter-finger gap (metres) of the Panda gripper: fully open about 0.08. Above OPEN_GAP_M it is open,
# below CLOSED_GAP_M closed (an empty grip or a thin rim), between the two a grip in motion or around a
# wide object.
OPEN_GAP_M = 0.070
CLOSED_GAP_M = 0.030
SO_FOLLOWER_JOINTS = tuple(
    f"{motor}.pos" for motor in ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
)
SO_GRIPPER_OPEN_AT, SO_GRIPPER_CLOSED_AT = 30.0, 10.0
LEKIWI_ARM_JOINTS = tuple(f"arm_{joint}" for joint in SO_FOLLOWER_JOINTS)
LEKIWI_BASE_VELOCITIES = ("x.vel", "y.vel", "theta.vel")
GRIPPER_FLAGS = ("--gripper-index", "--gripper-open-at", "--gripper-closed-at")


@dataclass(frozen=True)
class RobotProfile:
    """One robot's state and action layout as the teachers read it.

    gripper_entries / gripper_signs: the opening is the sum of sign * state[entry] (LIBERO's Panda: its
        two finger joints at +gap/2 and -gap/2, so (6, 7) with (+1, -1); an SO-101: entry 5 alone).
    open_at / closed_at: OPEN at an opening of open_at or more, CLOSED at closed_at or less.
    state_names: what the state's entries are, in the HTTP teacher's prompt.
    action_names: the action layout a dataset of this robot must have (None: any, e.g. LIBERO's public
        datasets, which name the same 7 deltas differently).
    """

    robot_type: str
    description: str
    state_names: tuple[str, ...]
    gripper_entries: tuple[int, ...]
    gripper_signs: tuple[float, ...]
    gripper_units: str
    open_at: float
    closed_at: float
    action_names: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        if self.open_at <= self.closed_at:
            raise InputError(
                f"robot profile {self.robot_type!r}: open_at ({self.open_at} {self.gripper_units}) must lie above "
                f"closed_at ({self.closed_at}); the thresholds are inverted (--gripper-open-at / --gripper-closed-at)"
            )
        if len(self.gripper_signs) != len(self.gripper_entries) or not self.gripper_entries:
            raise InputError(
                f"robot profile {self.robot_type!r}: expected one sign per gripper entry, got entries "
                f"{self.gripper_entries} and signs {self.gripper_signs}"
            )

    def gripper_opening(self, state) -> float:
        return sum(
            sign * float(state[entry]) for entry, sign in zip(self.gripper_entries, self.gripper_signs, strict=True)
        )

    def gripper_state(self, state) -> GripperState:
        """The gripper's state in the THINK vocabulary (the teachers' gripper hint)."""
        return self.gripper_state_of_opening(self.gripper_opening(state))

    def gripper_state_of_opening(self, opening: float) -> GripperState:
        if opening >= self.open_at:
            return GripperState.OPEN
        if opening <= self.closed_at:
            return GripperState.CLOSED
        return GripperState.PARTIALLY_CLOSED

    def check_features(self, features: dict, where: str) -> None:
        """Refuse a dataset (its `meta/info.json` features) whose state or action this profile cannot read."""
        state = features.get("observation.state")
        if state is None or len(state["shape"]) != 1:
            raise InputError(f"{where}: observation.state: expected a 1-d state feature, got {state}")
        size = state["shape"][0]
        outside = [entry for entry in self.gripper_entries if not 0 <= entry < size]
        if outside:
            raise InputError(
                f"{where}: gripper index {outside} of robot profile {self.robot_type!r} is out of range: "
                f"observation.state has {size} entries (0..{size - 1}); pass --gripper-index"
            )
        if len(self.state_names) != size:
            raise InputError(
                f"{where}: observation.state: robot profile {self.robot_type!r} expects {len(self.state_names)} "
                f"entries ({', '.join(self.state_names)}), found {size}"
            )
        action_names = features.get("action", {}).get("names")
        if self.action_names is not None and list(action_names or []) != list(self.action_names):
            raise InputError(
                f"{where}: action.names: robot profile {self.robot_type!r} expects {list(self.action_names)}, "
                f"found {action_names}"
            )


LIBERO_PANDA = RobotProfile(
    robot_type="libero_panda",
    description="a Franka Panda in LIBERO's tabletop scenes",
    state_names=("eef x", "eef y", "eef z", "axis-angle x", "axis-angle y", "axis-angle z", "finger +", "finger -"),
    gripper_entries=(6, 7),
    gripper_signs=(1.0, -1.0),
    gripper_units="m",
    open_at=OPEN_GAP_M,
    closed_at=CLOSED_GAP_M,
)
FRANKA_KITCHEN = RobotProfile(
    robot_type="franka_kitchen",
    description="a Franka Panda in the Franka Kitchen scene",
    state_names=(*(f"joint {i}" for i in range(1, 8)), "right finger opening", "left finger opening"),
    gripper_entries=(7, 8),
    gripper_signs=(1.0, 1.0),
    gripper_units="m",
    open_at=OPEN_GAP_M,
    closed_at=CLOSED_GAP_M,
)


def _so_arm_state_names(joints: tuple[str, ...]) -> tuple[str, ...]:
    return tuple(f"{name} ({'0 closed-100 open' if 'gripper' in name else 'degrees'})" for name in joints)


def _so_arm(robot_type: str, description: str, state_names: tuple[str, ...], action_names: tuple[str, ...]):
    """A robot whose gripper is the SO follower's: entry 5, percent of the calibrated range, SO thresholds."""
    return RobotProfile(
        robot_type=robot_type,
        description=description,
        state_names=state_names,
        gripper_entries=(5,),
        gripper_signs=(1.0,),
        gripper_units="percent of the calibrated range",
        open_at=SO_GRIPPER_OPEN_AT,
        closed_at=SO_GRIPPER_CLOSED_AT,
        action_names=action_names,
    )


def _so_follower(robot_type: str, arm: str) -> RobotProfile:
    description = f"an {arm} arm (5 joints and a gripper) on a table, filmed from the front and from its wrist"
    return _so_arm(robot_type, description, _so_arm_state_names(SO_FOLLOWER_JOINTS), SO_FOLLOWER_JOINTS)


LEKIWI = _so_arm(
    "lekiwi_client",
    "a LeKiwi: an SO-101 arm (5 joints and a gripper) on a three-omniwheel mobile base, filmed from the front "
    "and from its wrist",
    (*_so_arm_state_names(LEKIWI_ARM_JOINTS), "x.vel (m/s)", "y.vel (m/s)", "theta.vel (deg/s)"),
    (*LEKIWI_ARM_JOINTS, *LEKIWI_BASE_VELOCITIES),
)


PROFILES: dict[str, RobotProfile] = {
    profile.robot_type: profile
    for profile in (
        LIBERO_PANDA,
        FRANKA_KITCHEN,
        _so_follower("so100_follower", "SO-100"),
        _so_follower("so101_follower", "SO-101"),
        LEKIWI,
    )
}
# Other names datasets of these robots carry: LIBERO's public LeRobot datasets ("panda", "libero"), a LeKiwi
# recorded through its robot class rather than its client ("lekiwi").
ALIASES = {"panda": "libero_panda", "libero": "libero_panda", "lekiwi": "lekiwi_client"}
# `cotinyvla demos` wrote "franka_panda" for LIBERO and Franka Kitchen recordings alike (before the
# profiles); their state sizes tell the two layouts apart.
LEGACY_BY_STATE_SIZE = {"franka_panda": {8: "libero_panda", 9: "franka_kitchen"}}


@dataclass(frozen=True)
class GripperOverride:
    """`--gripper-index` / `--gripper-open-at` / `--gripper-closed-at`: None where not given."""

    index: int | None = None
    open_at: float | None = None
    closed_at: float | None = None

    def given(self) -> bool:
        return any(value is not None for value in (self.index, self.open_at, self.closed_at))


def profile_for_dataset(info: dict, robot_type: str | None = None, gripper=GripperOverride()) -> RobotProfile:
    """The profile of the robot a dataset was recorded with (`meta/info.json`), overrides applied."""
    name = robot_type or info.get("robot_type")
    state_size = (info["features"].get("observation.state") or {}).get("shape", [None])[0]
    name = ALIASES.get(name, LEGACY_BY_STATE_SIZE.get(name, {}).get(state_size, name))
    profile = PROFILES.get(name)
    if profile is None:
        missing = [
            flag
            for flag, value in zip(GRIPPER_FLAGS, (gripper.index, gripper.open_at, gripper.closed_at), strict=True)
            if value is None
        ]
        if missing:
            raise InputError(
                f"robot_type {name!r} has no robot profile (known: {sorted(PROFILES)}): pass --robot-type with "
                f"one of those, or describe its gripper with {' '.join(missing)}"
            )
        return RobotProfile(
            robot_type=str(name),
            description=f"a {name} robot arm" if name else "a robot arm",
            state_names=tuple(f"state[{i}]" for i in range(state_size or 0)),
            gripper_entries=(gripper.index,),
            gripper_signs=(1.0,),
            gripper_units="state units",
            open_at=gripper.open_at,
            closed_at=gripper.closed_at,
        )
    if not gripper.given():
        return profile
    entries = (gripper.index,) if gripper.index is not None else profile.gripper_entries
    return replace(
        profile,
        gripper_entries=entries,
        gripper_signs=(1.0,) if gripper.index is not None else profile.gripper_signs,
        open_at=profile.open_at if gripper.open_at is None else gripper.open_at,
        closed_at=profile.closed_at if gripper.closed_at is None else gripper.closed_at,
    )
