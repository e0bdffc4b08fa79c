"""Held-out rewrites of LIBERO instructions: wordings no training paraphrase uses.

The offline robustness suite's language axis (`perturbations.py`) and the `held_out_paraphrase`
test-time intervention draw from them, so lexical robustness can be measured beyond the 800 training
paraphrases (`data/paraphrase.py`): level 1 changes the leading verb to one the paraphrases never use, each
further level adds a clause, filler words or a preamble sentence; the objects, relations and goal are
untouched.
"""

from __future__ import annotations

import numpy as np

from lerobot_cotinyvla.envs.libero import leading_verb

# Verbs the training paraphrases never use (`data.paraphrase.VERBS` holds theirs), per leading verb of LIBERO's tasks.
HELD_OUT_VERBS = {
    "pick up": ("collect", "snatch", "scoop up"),
    "put": ("deposit", "stow", "plant"),
    "open": ("swing open", "pry open", "crack open"),
    "turn on": ("start", "fire up", "light up"),
    "push": ("press", "shift", "budge"),
}
# Added in this order as the level grows: a manner clause, filler words, a preamble, a second clause.
MANNER_CLAUSES = ("carefully", "slowly", "when you are ready", "as gently as you can")
FILLERS = ("okay so", "alright", "now then", "um")
PREAMBLES = ("There are a few things on the table.", "Look at the scene in front of you.", "Here is your next job.")
SECOND_CLAUSES = ("without knocking anything over", "and keep the gripper steady", "and do not rush")


def rewrite_instruction(instruction: str, level: int, rng: np.random.Generator) -> str:
    """A held-out rewrite of a LIBERO instruction; its objects, relations and goal are untouched."""
    if level == 0:
        return instruction
    verb = leading_verb(instruction)
    text = f"{_choice(HELD_OUT_VERBS[verb], rng)}{instruction[len(verb) :]}"
    manner, filler, preamble, second = (
        _choice(options, rng) for options in (MANNER_CLAUSES, FILLERS, PREAMBLES, SECOND_CLAUSES)
    )
    if level >= 2:
        text = f"{text} {manner}"
    if level >= 3:
        text = f"{filler}, {text}"
    if level >= 4:
        text = f"{preamble} {text[0].upper()}{text[1:]}"
    if level >= 5:
        text = f"{text} {second}"
    return text


def _choice(options: tuple[str, ...], rng: np.random.Generator) -> str:
    return options[int(rng.integers(len(options)))]
