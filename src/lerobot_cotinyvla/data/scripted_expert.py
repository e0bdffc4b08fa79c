"""A scripted pick-and-place expert for LIBERO from the simulator's privileged state.

It emits the same 7-dim actions a policy does (end-effector position/rotation deltas in [-1, 1] for
robosuite's OSC_POSE controller, gripper -1 open / +1 closed) and walks through fixed phases: above
the object, down, close, lift, above the target, down, open. The object and target are LIBERO's
`obj_of_interest` of the task (the first is grasped, the second receives it). Bowls are gripped by the
rim, from the +y side unless something (a drawer wall) leaves the open fingers no room there.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import mujoco
import numpy as np

GRIPPER_OPEN, GRIPPER_CLOSED = -1.0, 1.0
# OSC_POSE maps an action of 1.0 to 5 cm per control step; a gain of 10 saturates beyond 10 cm of error.
POSITION_GAIN = 10.0
# OSC_POSE maps a rotation action of 1.0 to 0.5 rad per step; 2.0 saturates beyond half a radian of yaw error.
YAW_GAIN = 2.0
# With a minimum place speed (`ExpertSettings.place_min_speed`) the place height counts as reached this close.
PLACE_HEIGHT_REACHED = 0.005
# The home pose's fingers close along y; a bowl gripped from another side turns them onto its radius.
DEFAULT_RIM_ANGLE = np.pi / 2
COLLISION_GEOMS = np.array([1, 0, 0, 0, 0, 0], dtype=np.uint8)  # robosuite/LIBERO put collision geoms in group 0


class Phase(enum.IntEnum):
    ABOVE_OBJECT = 1
    DOWN_TO_OBJECT = 2
    CLOSE = 3
    LIFT = 4
    ABOVE_TARGET = 5
    DOWN_TO_TARGET = 6
    OPEN = 7
    DONE = 8


@dataclass
class ExpertSettings:
    hover_height: float = 0.12
    # Bowls are taken by the rim (the fingers close along the rim's radius), everything else in the middle.
    bowl_rim_offset: float = 0.035
    rim_room: float = 0.1  # free distance from the bowl's center the open fingers need on the gripped side
    bowl_grasp_height: float = 0.01
    object_grasp_height: float = 0.0
    # A wine bottle stands 15.8 cm tall and the hand's collision hull reaches down to 3 cm above the grip point:
    # lowered to the bottle's middle the hand lands on the neck and topples it, so it is gripped by the neck's top.
    bottle_grasp_height: float = 0.135
    carry_height: float = 0.25  # held object above the target while moving: clears basket rims
    place_height: float = 0.03
    basket_drop_height: float = 0.10
    position_tolerance: float = 0.012
    # With a descent radius the way down starts while the gripper (or the held object) is still closing in over
    # its end point: the goal height falls linearly from the hover/carry height to the end height as the
    # horizontal error falls from `position_tolerance + descent_radius` to `position_tolerance`, so the action
    # is a continuous function of the state where the phase switches. 0 (default) moves over first and then
    # down, a step in the commanded height at the tolerance (docs/training.md measures both).
    descent_radius: float = 0.0
    # The via points (over the object, the top of the lift, over the target) need no precision: with a via
    # tolerance the expert leaves them once this close instead of closing in to `position_tolerance`. The
    # proportional controller's slow last centimetres, where the state barely changes and the next phase's
    # start cannot be told from it, then never happen there. None (default) uses `position_tolerance`.
    via_tolerance: float | None = None
    # The way down onto the target ends, and the fingers open, once the held object is this close to its
    # place point: the object drops the rest. The same slow last centimetres as at the via points, where
    # a policy that creeps down never reaches the state the expert opens in. None uses `position_tolerance`.
    place_tolerance: float | None = None
    # The way down onto the target never slows below this action (OSC_POSE's units: 0.3 is about 3.5 mm per
    # step), and the fingers open once the held object is at its place height (and within the place tolerance
    # horizontally). The proportional approach slows to a creep over its last centimetres and opens where the
    # 3-D error falls under the tolerance: a policy that learnt the creep from it stops a few millimetres above
    # that state and never opens. At a steady speed the fingers open at one height, which the hand's height
    # tells. 0 (default) approaches proportionally all the way.
    place_min_speed: float = 0.0
    # Once at its place point the hand stands still this many steps, fingers closed, before they open. Then
    # "stopped over the target, holding" is a state the demonstrations stay in and always leave by opening:
    # a policy that arrives there and stops opens within its chunk, where without the hold that state lasted
    # one frame and the policy hesitated there with the gripper at +0.9 (docs/training.md). 0: no hold.
    place_hold_steps: int = 0
    gripper_steps: int = 12
    phase_step_limit: int = 80


class PickPlaceExpert:
    """Closed-loop phase machine over the object and target positions read from the simulator."""

    def __init__(
        self,
        object_name: str,
        target_name: str,
        settings: ExpertSettings | None = None,
        rim_angle: float = DEFAULT_RIM_ANGLE,
    ):
        self.object_name = object_name
        self.target_name = target_name
        self.settings = settings or ExpertSettings()
        self.phase = Phase.ABOVE_OBJECT
        self.steps_in_phase = 0
        self.phase_start_eef: np.ndarray | None = None
        self.hold_left: int | None = None  # steps still to stand at the place point (`place_hold_steps`)
        s = self.settings
        is_bowl = "bowl" in object_name
        self.place_height = s.basket_drop_height if "basket" in target_name else s.place_height
        self.rim_angle = rim_angle
        rim = s.bowl_rim_offset * np.array([np.cos(rim_angle), np.sin(rim_angle)])
        grasp_height = s.bottle_grasp_height if "bottle" in object_name else s.object_grasp_height
        self.grasp_offset = np.array([*rim, s.bowl_grasp_height] if is_bowl else [0.0, 0.0, grasp_height])

    @classmethod
    def for_env(cls, simulator, settings: ExpertSettings | None = None) -> PickPlaceExpert:
        """The expert for the task of a LIBERO robosuite env (just reset), gripping a bowl from a side with room."""
        settings = settings or ExpertSettings()
        object_name, target_name = simulator.obj_of_interest[:2]
        rim_angle = free_rim_angle(simulator, object_name, settings) if "bowl" in object_name else DEFAULT_RIM_ANGLE
        return cls(object_name, target_name, settings, rim_angle)

    def goal(self, sim_obs: dict) -> np.ndarray | None:
        s = self.settings
        obj = sim_obs[f"{self.object_name}_pos"]
        target = (
            sim_obs[f"{self.target_name}_pos"] if f"{self.target_name}_pos" in sim_obs else sim_obs[self.target_name]
        )
        eef = sim_obs["robot0_eef_pos"]
        if self.phase_start_eef is None:
            self.phase_start_eef = np.array(eef)
        grasp = obj + self.grasp_offset
        # While carrying, the held object (not the gripper) is steered over the target.
        place = target + [0, 0, self.place_height]
        hover = s.hover_height * self.descent_left(grasp - eef)
        carry = self.place_height + (s.carry_height - self.place_height) * self.descent_left(place - obj)
        return {
            Phase.ABOVE_OBJECT: grasp + [0, 0, hover],
            Phase.DOWN_TO_OBJECT: grasp,
            # Relative to where the grasp ended: the held object moves with the gripper.
            Phase.LIFT: self.phase_start_eef + [0, 0, s.carry_height],
            Phase.ABOVE_TARGET: eef + (target + [0, 0, carry] - obj),
            Phase.DOWN_TO_TARGET: eef + (place - obj),
            Phase.DONE: target + [0, 0, s.hover_height],
        }.get(self.phase)

    def act(self, sim_obs: dict) -> np.ndarray:
        eef = sim_obs["robot0_eef_pos"]
        goal = self.goal(sim_obs)
        gripper = GRIPPER_CLOSED if Phase.CLOSE <= self.phase <= Phase.DOWN_TO_TARGET else GRIPPER_OPEN
        action = np.zeros(7, dtype=np.float32)
        action[6] = gripper
        self.steps_in_phase += 1
        if self.hold_left is not None:  # at the place point, fingers closed: stand still, then open
            self.hold_left -= 1
            if self.hold_left == 0:
                self.hold_left = None
                self.advance()
            return action
        if goal is None:  # CLOSE / OPEN: hold still while the fingers move
            if self.steps_in_phase >= self.settings.gripper_steps:
                self.advance()
            return action
        error = goal - eef
        action[:3] = np.clip(POSITION_GAIN * error, -1.0, 1.0)
        if self.phase is Phase.DOWN_TO_TARGET and error[2] < 0:
            action[2] = min(action[2], -self.settings.place_min_speed)
        if self.rim_angle != DEFAULT_RIM_ANGLE:
            action[5] = np.clip(YAW_GAIN * yaw_error(sim_obs["robot0_eef_quat"], self.rim_angle), -1.0, 1.0)
        # With a descent funnel the phases above an end point end once over it; the height follows continuously.
        over_only = self.phase in (Phase.ABOVE_OBJECT, Phase.ABOVE_TARGET) and self.settings.descent_radius > 0
        reached = np.linalg.norm(error[:2] if over_only else error) < self.tolerance()
        if self.phase is Phase.DOWN_TO_TARGET and self.settings.place_min_speed > 0:
            reached = error[2] > -PLACE_HEIGHT_REACHED and np.linalg.norm(error[:2]) < self.tolerance()
        if self.phase is not Phase.DONE and (reached or self.steps_in_phase >= self.settings.phase_step_limit):
            if self.phase is Phase.DOWN_TO_TARGET and self.settings.place_hold_steps > 0:
                self.hold_left = self.settings.place_hold_steps
            else:
                self.advance()
        return action

    def tolerance(self) -> float:
        """How close the current phase's end point must be reached (m)."""
        s = self.settings
        if s.via_tolerance is not None and self.phase in (Phase.ABOVE_OBJECT, Phase.LIFT, Phase.ABOVE_TARGET):
            return s.via_tolerance
        if s.place_tolerance is not None and self.phase is Phase.DOWN_TO_TARGET:
            return s.place_tolerance
        return s.position_tolerance

    def descent_left(self, error: np.ndarray) -> float:
        """Fraction of the way down still ahead for a horizontal error (1 far away, 0 over the end point)."""
        s = self.settings
        if s.descent_radius <= 0:
            return 1.0
        return float(np.clip((np.linalg.norm(error[:2]) - s.position_tolerance) / s.descent_radius, 0.0, 1.0))

    def advance(self) -> None:
        self.phase = Phase(self.phase + 1)
        self.steps_in_phase = 0
        self.phase_start_eef = None


def free_rim_angle(simulator, object_name: str, settings: ExpertSettings, directions: int = 24) -> float:
    """The side (angle about z) to grip a bowl's rim from: +y if the fingers have room there, else the roomiest.

    Room is how far horizontal rays from the bowl's center, at the fingers' heights, travel before hitting
    a collision geom other than the bowl's own.
    """
    model, data = simulator.sim.model._model, simulator.sim.data._data
    bowl = model.body(f"{object_name}_main").id
    starts = data.xpos[bowl] + np.outer(settings.bowl_grasp_height + np.array([0.0, 0.02, 0.04]), [0, 0, 1])
    hit = np.zeros(1, dtype=np.int32)

    def room(angle: float) -> float:
        direction = np.array([np.cos(angle), np.sin(angle), 0.0])
        distances = [mujoco.mj_ray(model, data, start, direction, COLLISION_GEOMS, 1, bowl, hit) for start in starts]
        return min((d if d >= 0 else np.inf) for d in distances)

    if room(DEFAULT_RIM_ANGLE) >= settings.rim_room:
        return DEFAULT_RIM_ANGLE
    return max(np.linspace(-np.pi, np.pi, directions, endpoint=False), key=room)


def yaw_error(eef_quat: np.ndarray, closing_angle: float) -> float:
    """Yaw (rad, in [-pi/2, pi/2)) that turns the fingers' closing axis (the eef y axis) onto `closing_angle`."""
    x, y, z, w = eef_quat  # robosuite quaternions are xyzw
    axis = np.arctan2(1 - 2 * (x * x + z * z), 2 * (x * y - w * z))
    return float((closing_angle - axis + np.pi / 2) % np.pi - np.pi / 2)
