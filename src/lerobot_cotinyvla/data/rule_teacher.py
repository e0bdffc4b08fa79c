"""A deterministic teacher: PLAN and THINK from the instruction and the recorded trajectory.

It stands in for the paper's 35B vision-language teacher where none is served (offline runs, tests).

PLAN: the instruction is split into clauses ("pick up X and place it on Y", "open X and put Y
inside", "turn on X and put Y on it", "put both A and B in C", ...) and each clause becomes a unit of
subgoals: pick-and-place (reach, grasp, lift, move above, lower, release), open (reach the handle,
grasp, pull open, release), close, turn on, push. Free-text pick-and-place instructions of a
recorded robot read the same way: any verb of PICK_VERBS takes the object ("grab the pink lego
brick, then put it in the box"), case, a closing full stop and "please" are ignored.

THINK: the trajectory's gripper events (closings and re-openings, from the gripper opening the robot's
profile reads from the state, `robot_profiles.py`) give one grasp cycle per unit that grasps. Within a
unit, frames before the closing are the approach (first half: reach, rest: grasp), frames while holding
are spread evenly over the carrying subgoals, frames after the re-opening are the release. When the
cycles do not match the units (a missed grasp, a push without closing the fingers) the episode's time is
spread evenly over the PLAN.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from lerobot_cotinyvla.data.cot_columns import labelled_chunk_starts
from lerobot_cotinyvla.errors import InputError
from lerobot_cotinyvla.reasoning import GripperState, Think
from lerobot_cotinyvla.robot_profiles import RobotProfile

# Verbs that take hold of the object a following "put it ..." clause places.
PICK_VERBS = ("pick up", "grab", "grasp", "take", "pick", "get", "fetch")
PLACE_VERBS = ("place", "put", "drop", "set", "move")
_CLAUSE_VERBS = (*PICK_VERBS, *PLACE_VERBS, "open", "close", "turn on", "push")
_RELATIONS = (
    "on top of", "to the front of", "to the right of", "to the left of", "inside", "into", "onto", "in", "on", "to",
)  # fmt: skip


@dataclass(frozen=True)
class Subgoal:
    text: str
    kind: str  # approach: before the grasp; grasp: the closing; carry: while holding; release: after


def pick_place(obj: str, relation: str, target: str) -> list[Subgoal]:
    lowered = "onto" if relation in ("on", "onto") else ("into" if relation in ("in", "inside", "into") else relation)
    # The full description ("black bowl next to the ramekin") picks the object out; once held, its name will do.
    short = re.split(r"\s(?:between|next to|from|on|in)\s", obj)[0]
    return [
        Subgoal(f"reach the {obj}", "approach"),
        Subgoal(f"grasp the {obj}", "grasp"),
        Subgoal(f"lift the {short}", "carry"),
        Subgoal(f"move above the {target}", "carry"),
        Subgoal(f"lower the {short} {lowered} the {target}", "carry"),
        Subgoal(f"release the {short}", "release"),
    ]


def open_thing(thing: str) -> list[Subgoal]:
    return [
        Subgoal(f"reach the handle of the {thing}", "approach"),
        Subgoal(f"grasp the handle of the {thing}", "grasp"),
        Subgoal(f"pull the {thing} open", "carry"),
        Subgoal(f"let go of the {thing}", "release"),
    ]


def close_thing(thing: str) -> list[Subgoal]:
    return [
        Subgoal(f"reach the door of the {thing}", "approach"),
        Subgoal(f"push the {thing} closed", "carry"),
        Subgoal(f"move away from the {thing}", "release"),
    ]


def turn_on(thing: str) -> list[Subgoal]:
    return [
        Subgoal(f"reach the knob of the {thing}", "approach"),
        Subgoal(f"grasp the knob of the {thing}", "grasp"),
        Subgoal(f"turn the {thing} on", "carry"),
        Subgoal(f"let go of the knob of the {thing}", "release"),
    ]


def push(obj: str, destination: str) -> list[Subgoal]:
    return [
        Subgoal(f"reach behind the {obj}", "approach"),
        Subgoal(f"push the {obj} {destination}", "carry"),
        Subgoal(f"move away from the {obj}", "release"),
    ]


def _strip_article(phrase: str) -> str:
    return re.sub(r"^(the|a|an)\s+", "", phrase.strip())


def _split_relation(phrase: str) -> tuple[str, str, str] | None:
    """'the X on top of the Y' -> (X, 'on top of', Y), splitting at the last relation word."""
    best = None
    for relation in _RELATIONS:
        for match in re.finditer(rf"\s{re.escape(relation)}(\s|$)", phrase):
            if (
                best is None
                or match.start() > best[0].start()
                or (match.start() == best[0].start() and len(relation) > len(best[1]))
            ):
                best = (match, relation)
    if best is None:
        return None
    match, relation = best
    return _strip_article(phrase[: match.start()]), relation, _strip_article(phrase[match.end() :])


def normalised(instruction: str) -> str:
    """Lower case, one space between words, no closing punctuation and no "please"."""
    text = " ".join(instruction.lower().split()).rstrip(".!")
    return re.sub(r"^please,?\s+|,?\s+please$", "", text)


def clauses(instruction: str) -> list[str]:
    """Split at ' and ', ', ' or ' then ' only where the next word starts a new action ('yellow and white
    mug' stays)."""
    verbs = "|".join(re.escape(v) for v in sorted(_CLAUSE_VERBS, key=len, reverse=True))
    separator = rf"(?:\s+and(?:\s+then)?|,(?:\s+and)?(?:\s+then)?|\s+then)\s+(?=(?:{verbs})\b)"
    return [c.strip() for c in re.split(separator, normalised(instruction))]


def pick_verb(clause: str) -> str | None:
    return next((verb for verb in PICK_VERBS if clause.startswith(verb + " ")), None)


def plan_units(instruction: str) -> list[list[Subgoal]]:
    """Subgoal units of an instruction, one per manipulation."""
    units: list[list[Subgoal]] = []
    held: str | None = None  # object picked up by a "pick up X" clause, placed by "place it ..."
    last_target: str | None = None
    for clause in clauses(instruction):
        verb = pick_verb(clause)
        if verb is not None:
            held = _strip_article(clause.removeprefix(verb + " "))
            continue
        if clause.startswith(tuple(f"{verb} it " for verb in PLACE_VERBS)) and held is not None:
            split = _split_relation(" " + clause.split(" ", 2)[2])
            if split is None:
                raise InputError(f"cannot read where to place the object in {clause!r}")
            _, relation, target = split
            units.append(pick_place(held, relation, target))
            held, last_target = None, target
        elif clause.startswith(tuple(f"{verb} " for verb in PLACE_VERBS)):
            body = clause.split(" ", 1)[1]
            if body.endswith(" inside") and last_target:
                units.append(pick_place(_strip_article(body.removesuffix(" inside")), "inside", last_target))
                continue
            split = _split_relation(" " + body)
            if split is None:
                raise InputError(f"cannot read the object and target of {clause!r}")
            obj, relation, target = split
            target = last_target if target == "it" and last_target else target
            if obj.startswith("both "):
                obj = obj.removeprefix("both ")
                parts = [_strip_article(p) for p in re.split(r"\s+and\s+(?=the\b)", obj)]
                if len(parts) == 1:  # "both moka pots"
                    singular = re.sub(r"s$", "", parts[0])
                    parts = [f"first {singular}", f"second {singular}"]
                units.extend(pick_place(part, relation, target) for part in parts)
            else:
                units.append(pick_place(obj, relation, target))
            last_target = target
        elif clause.startswith("open "):
            last_target = _strip_article(clause.removeprefix("open "))
            units.append(open_thing(last_target))
        elif clause.startswith("close "):
            thing = _strip_article(clause.removeprefix("close "))
            units.append(close_thing(last_target if thing == "it" and last_target else thing))
        elif clause.startswith("turn on "):
            last_target = _strip_article(clause.removeprefix("turn on "))
            units.append(turn_on(last_target))
        elif clause.startswith("push "):
            split = re.match(r"push (?:the )?(?P<obj>.+?) (?P<dest>to .+)$", clause)
            if split is None:
                raise InputError(f"cannot read what to push where in {clause!r}")
            units.append(push(split["obj"], split["dest"]))
        else:
            raise InputError(f"the rule teacher cannot read the clause {clause!r} of {instruction!r}")
    if held is not None:
        raise InputError(f"{instruction!r} picks up the {held} but never places it")
    return units


def plan_for(instruction: str) -> list[str]:
    return [subgoal.text for unit in plan_units(instruction) for subgoal in unit]


def grasp_cycles(states: np.ndarray, profile: RobotProfile) -> list[tuple[int, int]]:
    """(closing frame, re-opening frame) of every grasp; an unfinished grasp ends at the last frame."""
    is_open = [profile.gripper_state(s) is GripperState.OPEN for s in states]
    cycles, start = [], None
    for frame, frame_open in enumerate(is_open):
        if start is None and not frame_open:
            start = frame
        elif start is not None and frame_open:
            cycles.append((start, frame))
            start = None
    if start is not None:
        cycles.append((start, len(states)))
    return cycles


def plan_steps(units: list[list[Subgoal]], states: np.ndarray, profile: RobotProfile) -> list[int]:
    """1-based PLAN step of every frame."""
    num_frames = len(states)
    total = sum(len(unit) for unit in units)
    cycles = grasp_cycles(states, profile)
    if len(cycles) != len(units) or not all(any(s.kind == "grasp" for s in unit) for unit in units):
        return [min(total, 1 + frame * total // num_frames) for frame in range(num_frames)]
    steps: list[int] = []
    offset, start = 0, 0
    for index, (unit, (close, release)) in enumerate(zip(units, cycles, strict=True)):
        kinds = [s.kind for s in unit]
        approach, grasp, release_step = kinds.index("approach"), kinds.index("grasp"), kinds.index("release")
        carry = [i for i, k in enumerate(kinds) if k == "carry"]
        # The release lasts a quarter of the way to the next closing (to the end for the last unit).
        end = num_frames if index == len(units) - 1 else release + (cycles[index + 1][0] - release) // 4
        for frame in range(start, end):
            if frame < close:
                step = approach if frame < (start + close) / 2 else grasp
            elif frame < release:
                step = carry[min(len(carry) - 1, (frame - close) * len(carry) // max(1, release - close))]
            else:
                step = release_step
            steps.append(offset + 1 + step)
        offset += len(unit)
        start = end
    return steps


def think_labels(
    instruction: str, states: np.ndarray, profile: RobotProfile, fps: int, chunk_size: int, every_chunk: bool = False
) -> tuple[list[str], list[tuple]]:
    """The PLAN and (timestamp, THINK) at 10 uniformly spaced chunk starts of one episode, or at every
    chunk start with ``every_chunk`` (the rule teacher costs nothing per label)."""
    units = plan_units(instruction)
    plan = [subgoal.text for unit in units for subgoal in unit]
    steps = plan_steps(units, states, profile)
    labels = []
    for frame in labelled_chunk_starts(len(states), chunk_size, every_chunk):
        step = steps[frame]
        gripper = profile.gripper_state(states[frame])
        next_action = plan[step] if step < len(plan) else "hold still, the task is done"
        labels.append((frame / fps, Think(step, plan[step - 1], gripper, next_action).format()))
    return plan, labels


def check_instructions(instructions_by_episode: dict[int, str]) -> None:
    """Refuse, before any labelling, the episodes whose instruction the parser cannot read."""
    unreadable = {}
    for instruction in sorted(set(instructions_by_episode.values())):
        try:
            plan_units(instruction)
        except InputError as e:
            unreadable[instruction] = str(e)
    if unreadable:
        listed = "; ".join(
            f"episode(s) {[e for e, text in sorted(instructions_by_episode.items()) if text == instruction]}: "
            f"{instruction!r} ({why})"
            for instruction, why in unreadable.items()
        )
        raise InputError(
            "the rule teacher reads pick-and-place instructions ('grab the X and put it in the Y') and LIBERO's; "
            f"it cannot parse {listed}. Label such a dataset with a served VLM: --teacher http"
        )
