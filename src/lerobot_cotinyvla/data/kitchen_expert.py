"""A scripted expert for Franka Kitchen sub-tasks from the simulator's privileged state.

Franka Kitchen's actions are joint velocities (9 values in [-1, 1], 2 rad/s or m/s at 1): 7 arm joints
and the two finger slides. The expert steers the `end_effector` site through Cartesian waypoints and
turns each Cartesian velocity into joint velocities by damped least squares on the site's Jacobian,
holding the hand's initial orientation (the fingers then close along world x, around the vertical
microwave handle). Each sub-task is a list of waypoints relative to a site of the kitchen model,
plus, for a door, an arc about its hinge.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from lerobot_cotinyvla.errors import InputError

ARM_JOINTS = 7
# Velocity action 1.0 commands 2 rad/s (or m/s) for one 0.08 s control step (gymnasium_robotics' FrankaRobot).
ACTION_SCALE = 2.0
CONTROL_DT = 0.08
# The arm's position servos sag under gravity: the expert integrates its joint velocities into a joint target
# and commands the velocity that reaches that target, so a lasting Cartesian error keeps moving the target.
MAX_TARGET_LEAD = 0.3  # rad between the integrated target and the arm
FINGERS_OPEN, FINGERS_CLOSED = 1.0, -1.0
POSITION_GAIN = 6.0  # 1/s: the Cartesian speed per metre of error
MAX_SPEED = 0.5  # m/s
ROTATION_GAIN = 2.0
DAMPING = 0.05


@dataclass(frozen=True)
class Waypoint:
    """Go to `site + offset` (metres, world frame; the site where it was when the expert started) with the
    fingers open or closed; `arc` (rad) turns the goal about the vertical hinge axis of `hinge_body` instead,
    from wherever the hand then is. The waypoint is reached within `tolerance` for `hold_steps` more steps."""

    offset: tuple[float, float, float]
    fingers: float = FINGERS_OPEN
    tolerance: float = 0.015
    arc: float = 0.0
    hold_steps: int = 0


@dataclass(frozen=True)
class Script:
    site: str  # the waypoints' anchor in the kitchen model
    waypoints: tuple[Waypoint, ...]
    hinge_body: str | None = None


# By FrankaKitchen-v1's sub-task name (envs/kitchen.py: KITCHEN_TASKS).
SCRIPTS = {
    "light switch": Script(
        "light_site",
        (
            # Closed fingers make a narrow tip: in front of the switch and to its right, then sweep it left.
            Waypoint((0.05, -0.08, 0.0), fingers=FINGERS_CLOSED),
            Waypoint((0.05, 0.0, 0.0), fingers=FINGERS_CLOSED),
            Waypoint((-0.06, 0.0, 0.0), fingers=FINGERS_CLOSED, tolerance=0.02),
        ),
    ),
    "microwave": Script(
        "microhandle_site",
        (
            Waypoint((0.0, -0.10, 0.0), tolerance=0.025),  # in front of the handle
            Waypoint((0.0, 0.0, 0.0), tolerance=0.025),
            Waypoint((0.0, 0.0, 0.0), fingers=FINGERS_CLOSED, tolerance=0.03, hold_steps=4),
            Waypoint((0.0, 0.0, 0.0), fingers=FINGERS_CLOSED, arc=-0.9, tolerance=0.03),
        ),
        hinge_body="microdoorroot",
    ),
}


class KitchenExpert:
    """Walks a sub-task's waypoints; `act` gives the 9-dim joint-velocity action for the current state."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, task: str):
        if task not in SCRIPTS:
            raise InputError(f"task: the Kitchen expert has scripts for {sorted(SCRIPTS)}, not {task!r}")
        self.model, self.data, self.script = model, data, SCRIPTS[task]
        self.site = model.site("end_effector").id
        self.anchor = data.site_xpos[model.site(self.script.site).id].copy()
        self.orientation = data.site_xmat[self.site].reshape(3, 3).copy()
        self.index = 0
        self.steps_held = 0
        self.goal: np.ndarray | None = None
        self.joint_target = data.qpos[:ARM_JOINTS].copy()

    @property
    def done(self) -> bool:
        return self.index >= len(self.script.waypoints)

    def waypoint_goal(self, waypoint: Waypoint) -> np.ndarray:
        if waypoint.arc == 0.0:
            return self.anchor + np.asarray(waypoint.offset)
        hinge = self.data.xpos[self.model.body(self.script.hinge_body).id]
        radius = self.data.site_xpos[self.site] - hinge
        c, s = np.cos(waypoint.arc), np.sin(waypoint.arc)
        return hinge + np.array([c * radius[0] - s * radius[1], s * radius[0] + c * radius[1], radius[2]])

    def act(self) -> np.ndarray:
        action = np.zeros(ARM_JOINTS + 2)
        if self.done:
            return action
        waypoint = self.script.waypoints[self.index]
        if self.goal is None:
            self.goal = self.waypoint_goal(waypoint)
        eef = self.data.site_xpos[self.site]
        error = self.goal - eef
        velocity = POSITION_GAIN * error
        speed = np.linalg.norm(velocity)
        if speed > MAX_SPEED:
            velocity *= MAX_SPEED / speed
        current = self.data.site_xmat[self.site].reshape(3, 3)
        rotation = 0.5 * sum(np.cross(current[:, i], self.orientation[:, i]) for i in range(3))
        twist = np.concatenate([velocity, ROTATION_GAIN * rotation])
        jacp = np.zeros((3, self.model.nv))
        jacr = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, self.data, jacp, jacr, self.site)
        jac = np.vstack([jacp, jacr])[:, :ARM_JOINTS]
        qdot = jac.T @ np.linalg.solve(jac @ jac.T + DAMPING**2 * np.eye(6), twist)
        joints = self.data.qpos[:ARM_JOINTS]
        lead = np.clip(self.joint_target + qdot * CONTROL_DT - joints, -MAX_TARGET_LEAD, MAX_TARGET_LEAD)
        self.joint_target = joints + lead
        action[:ARM_JOINTS] = np.clip((self.joint_target - joints) / (ACTION_SCALE * CONTROL_DT), -1.0, 1.0)
        action[ARM_JOINTS:] = waypoint.fingers
        if np.linalg.norm(error) < waypoint.tolerance:
            self.steps_held += 1
            if self.steps_held > waypoint.hold_steps:
                self.index += 1
                self.steps_held = 0
                self.goal = None
        return action
