"""The paper's paraphrase procedure: PARAPHRASES_PER_INSTRUCTION paraphrases of each LIBERO instruction, seeded.

Each paraphrase combines three controlled substitutions (paper, Sec. 3.4):
- verb substitution from a controlled vocabulary (`pick up` -> grab, lift, fetch, retrieve, ...);
- object-synonym substitution from a controlled lexicon (`black bowl` -> dark bowl, `stove` ->
  stovetop, cooktop) and relation synonyms (`next to` -> beside);
- one of five politeness/register templates (direct, "please", "could you", "would you mind",
  "I'd like you to"), a register marker on about one paraphrase in six.
Every lexicon entry keeps what identifies its object in the scene (the noun, and the colour, position
or material that tells it from the other objects), so `is_executable` can check any paraphrase, ours or
an LLM's, against the base instruction.

An instruction outside LIBERO (a recorded robot's free text, "grab the pink lego brick and put it in
the box") is paraphrased the same way when it starts with a verb of VERBS: objects outside the
lexicon are kept word for word, so the paraphrase still names them. One that starts with another
verb cannot be paraphrased (`UnparaphrasableError`); `cotinyvla annotate` lists those.
"""

from __future__ import annotations

import random
import re
from dataclasses import dataclass

from rapidfuzz.distance import Levenshtein

from lerobot_cotinyvla.envs.libero import LIBERO_SUITES, leading_verb, suite_instructions
from lerobot_cotinyvla.errors import InputError

PARAPHRASES_PER_INSTRUCTION = 20  # the paper's count
REGISTER_MARKER_PROBABILITY = 1 / 6
# Probabilities of keeping a phrase as it is (tuned so the set's statistics sit near the paper's).
KEEP_OBJECT, KEEP_RELATION, KEEP_SECOND_VERB = 0.2, 0.25, 0.15
DROP_ALL_ARTICLES, DROP_FIRST_ARTICLE = 0.3, 0.25

# Leading verb phrase -> [(imperative, gerund)]. The base verb itself is never chosen: every paraphrase
# changes its verb.
VERBS: dict[str, list[tuple[str, str]]] = {
    "pick up": [
        ("grab", "grabbing"),
        ("lift", "lifting"),
        ("fetch", "fetching"),
        ("retrieve", "retrieving"),
        ("take", "taking"),
        ("get", "getting"),
        ("pick", "picking"),
    ],
    "put": [
        ("place", "placing"),
        ("set", "setting"),
        ("move", "moving"),
        ("position", "positioning"),
        ("lay", "laying"),
        ("transfer", "transferring"),
    ],
    "open": [("pull open", "pulling open"), ("slide open", "sliding open"), ("draw open", "drawing open")],
    "turn on": [
        ("switch on", "switching on"),
        ("power on", "powering on"),
        ("activate", "activating"),
        ("ignite", "igniting"),
    ],
    "push": [("slide", "sliding"), ("shove", "shoving"), ("nudge", "nudging"), ("move", "moving")],
    # Pick-and-place verbs of free-text instructions (a recorded robot's tasks).
    "grab": [("pick up", "picking up"), ("take", "taking"), ("get", "getting"), ("fetch", "fetching")],
    "take": [("grab", "grabbing"), ("pick up", "picking up"), ("get", "getting"), ("fetch", "fetching")],
    "pick": [("grab", "grabbing"), ("pick up", "picking up"), ("take", "taking"), ("get", "getting")],
    "get": [("grab", "grabbing"), ("pick up", "picking up"), ("take", "taking"), ("fetch", "fetching")],
    "place": [("put", "putting"), ("set", "setting"), ("move", "moving"), ("lay", "laying")],
    "move": [("put", "putting"), ("place", "placing"), ("transfer", "transferring"), ("carry", "carrying")],
    "drop": [("put", "putting"), ("place", "placing"), ("set", "setting"), ("lay", "laying")],
}
# Phrases after the first clause: second verbs and the pronoun clause.
SECOND_VERBS: dict[str, list[str]] = {
    "and place it": ["and set it", "and put it", "and leave it", "and drop it", "and rest it"],
    "and put": ["and place", "and set", "and move"],
    "and close it": ["and shut it", "and close it up", "then shut it"],
}
# Object phrase -> equivalents that keep its identity (longest phrases are matched first).
OBJECTS: dict[str, list[str]] = {
    "black bowl": ["dark bowl", "dark-coloured bowl", "black dish bowl"],
    "cookie box": ["box of cookies", "cookie tin box"],
    "wooden cabinet": ["wood cabinet", "timber cabinet"],
    "alphabet soup": ["alphabet soup can", "can of alphabet soup"],
    "cream cheese box": ["box of cream cheese", "cream cheese package"],
    "cream cheese": ["cream cheese tub", "tub of cream cheese"],
    "salad dressing": ["salad dressing bottle", "bottle of salad dressing"],
    "bbq sauce": ["barbecue sauce", "bbq sauce bottle"],
    "ketchup": ["ketchup bottle", "tomato ketchup"],
    "tomato sauce": ["tomato sauce can", "can of tomato sauce"],
    "butter": ["butter box", "pack of butter"],
    "milk": ["milk carton", "carton of milk"],
    "chocolate pudding": ["chocolate pudding cup", "pudding of chocolate"],
    "orange juice": ["orange juice carton", "carton of orange juice"],
    "wine bottle": ["bottle of wine", "wine flask bottle"],
    "moka pots": ["moka coffee pots", "moka espresso pots"],
    "moka pot": ["moka coffee pot", "moka espresso pot"],
    "yellow and white mug": ["yellow-and-white mug", "yellow and white cup"],
    "white mug": ["white cup", "white coffee mug"],
    "top drawer": ["upper drawer", "uppermost drawer"],
    "middle drawer": ["center drawer", "central drawer"],
    "bottom drawer": ["lowest drawer", "lower drawer"],
    "table center": ["the center of the table", "the middle of the table"],
    "stove": ["stovetop", "cooktop"],
    "cabinet": ["cupboard", "storage cabinet"],
    "basket": ["wicker basket", "basket bin"],
    "plate": ["dish plate", "serving plate"],
    "left plate": ["plate on the left", "left-hand plate"],
    "right plate": ["plate on the right", "right-hand plate"],
    "rack": ["wine rack", "bottle rack"],
    "microwave": ["microwave oven"],
    "caddy": ["desk caddy", "organizer caddy"],
    "ramekin": ["small ramekin", "ramekin dish"],
    "book": ["hardcover book", "book volume"],
    "bowl": ["bowl", "mixing bowl"],
    "back compartment": ["rear compartment", "back section"],
}
RELATIONS: dict[str, list[str]] = {
    "next to": ["beside", "alongside", "by"],
    "on top of": ["atop", "onto the top of"],
    "to the front of": ["toward the front of", "to the front edge of"],
    "to the right of": ["to the right side of", "right of"],
    "between": ["in between"],
}
REGISTER_TEMPLATES = (
    "{imperative}",
    "please {imperative}",
    "could you {imperative}?",
    "would you mind {gerund}?",
    "I'd like you to {imperative}",
)
REGISTER_MARKERS = ("please", "could you", "would you mind", "i'd like you to")
GERUNDS = {
    "place": "placing",
    "set": "setting",
    "put": "putting",
    "leave": "leaving",
    "drop": "dropping",
    "rest": "resting",
    "move": "moving",
    "close": "closing",
    "shut": "shutting",
}

_WORD = re.compile(r"[a-z0-9']+(?:-[a-z0-9']+)*")


def words(text: str) -> list[str]:
    return _WORD.findall(text.lower())


def _phrase_pattern(phrases) -> re.Pattern:
    alternatives = sorted(phrases, key=len, reverse=True)
    return re.compile(r"\b(" + "|".join(re.escape(p) for p in alternatives) + r")\b")


_OBJECT_PATTERN = _phrase_pattern(OBJECTS)
_RELATION_PATTERN = _phrase_pattern(RELATIONS)
_SECOND_VERB_PATTERN = _phrase_pattern(SECOND_VERBS)


class UnparaphrasableError(InputError):
    """The controlled lexicon cannot paraphrase an instruction."""


def normalised(instruction: str) -> str:
    """Lower case, one space between words, no closing full stop (LIBERO's instructions are so already)."""
    return " ".join(instruction.lower().split()).rstrip(".!")


def paraphrase_verb(instruction: str) -> str:
    """The verb phrase of VERBS a (normalised) instruction starts with."""
    for verb in sorted(VERBS, key=len, reverse=True):
        if instruction.startswith(verb + " "):
            return verb
    raise UnparaphrasableError(f"{instruction!r} starts with none of the paraphrase lexicon's verbs {sorted(VERBS)}")


def object_mentions(instruction: str) -> list[str]:
    return [match.group(1) for match in _OBJECT_PATTERN.finditer(normalised(instruction))]


def is_executable(base: str, paraphrase: str) -> bool:
    """Every object of the base instruction is named in the paraphrase by itself or a lexicon equivalent."""
    text = " ".join(words(paraphrase))
    for mention in object_mentions(base):
        forms = [mention, *OBJECTS[mention]]
        if not any(re.search(rf"\b{re.escape(' '.join(words(form)))}\b", text) for form in forms):
            return False
    return True


def _substitute(pattern: re.Pattern, table: dict[str, list[str]], text: str, rng: random.Random, keep: float) -> str:
    def choose(match: re.Match) -> str:
        phrase = match.group(1)
        return phrase if rng.random() < keep else rng.choice(table[phrase])

    return pattern.sub(choose, text)


def paraphrase_once(instruction: str, rng: random.Random) -> tuple[str, bool]:
    """One paraphrase and whether it carries a register marker."""
    instruction = normalised(instruction)
    verb = paraphrase_verb(instruction)
    rest = instruction[len(verb) + 1 :]
    rest = _substitute(_OBJECT_PATTERN, OBJECTS, rest, rng, keep=KEEP_OBJECT)
    rest = _substitute(_RELATION_PATTERN, RELATIONS, rest, rng, keep=KEEP_RELATION)
    rest = _substitute(_SECOND_VERB_PATTERN, SECOND_VERBS, rest, rng, keep=KEEP_SECOND_VERB)
    # Terse register: drop every article ("grab dark bowl beside ramekin ...") or just the first one.
    articles = rng.random()
    if articles < DROP_ALL_ARTICLES:
        rest = re.sub(r"\bthe ", "", rest)
    elif articles < DROP_ALL_ARTICLES + DROP_FIRST_ARTICLE:
        rest = re.sub(r"\bthe ", "", rest, count=1)
    imperative, gerund = rng.choice(VERBS[verb])
    marked = rng.random() < REGISTER_MARKER_PROBABILITY
    template = rng.choice(REGISTER_TEMPLATES[1:]) if marked else REGISTER_TEMPLATES[0]
    # "would you mind" takes gerunds in every clause: "... and placing it on the plate?"
    gerund_rest = re.sub(r"\b(and|then) (\w+)\b", lambda m: f"{m[1]} {GERUNDS.get(m[2], m[2])}", rest)
    return template.format(imperative=f"{imperative} {rest}", gerund=f"{gerund} {gerund_rest}"), marked


def paraphrases_for(instruction: str, seed: int, count: int = PARAPHRASES_PER_INSTRUCTION) -> list[str]:
    """``count`` distinct, executable paraphrases of one instruction, deterministic for a seed."""
    rng = random.Random(f"{seed}:{instruction}")
    found: list[str] = []
    for _ in range(200 * count):
        candidate, _ = paraphrase_once(instruction, rng)
        if candidate != instruction and candidate not in found and is_executable(instruction, candidate):
            found.append(candidate)
            if len(found) == count:
                return found
    raise UnparaphrasableError(f"only {len(found)} distinct paraphrases of {instruction!r}; extend the lexicon")


def libero_instructions() -> list[str]:
    """The 40 base instructions of LIBERO's four suites, read from the installed LIBERO benchmark."""
    return [instruction for suite in LIBERO_SUITES for instruction in suite_instructions(suite)]


def paraphrase_set(instructions: list[str], seed: int = 42) -> dict[str, list[str]]:
    return {instruction: paraphrases_for(instruction, seed) for instruction in instructions}


@dataclass(frozen=True)
class CoverageRow:
    """The paper's coverage statistics for one base instruction (or all of them)."""

    instruction: str
    variants: int
    unique: int
    words: float
    jaccard: float
    levenshtein: float
    new_tokens: float
    register: int
    verb_changed: int


def coverage(instruction: str, paraphrases: list[str]) -> CoverageRow:
    base_words = set(words(instruction))
    verb = leading_verb(instruction)
    n = len(paraphrases)
    jaccard = levenshtein_ratio = new = 0.0
    register = verb_changed = 0
    for paraphrase in paraphrases:
        para_words = set(words(paraphrase))
        jaccard += len(base_words & para_words) / len(base_words | para_words)
        levenshtein_ratio += Levenshtein.normalized_similarity(instruction, paraphrase)
        new += len(para_words - base_words)
        lowered = paraphrase.lower()
        register += any(lowered.startswith(m) or f" {m} " in f" {lowered} " for m in REGISTER_MARKERS)
        verb_changed += not any(
            lowered.startswith(prefix + verb) for prefix in ("", *[m + " " for m in REGISTER_MARKERS])
        )
    return CoverageRow(
        instruction,
        n,
        len(set(paraphrases)),
        sum(len(words(p)) for p in paraphrases) / n,
        jaccard / n,
        levenshtein_ratio / n,
        new / n,
        register,
        verb_changed,
    )


def coverage_total(rows: list[CoverageRow]) -> CoverageRow:
    n = sum(r.variants for r in rows)

    def mean(field: str) -> float:
        return sum(getattr(r, field) * r.variants for r in rows) / n

    return CoverageRow(
        "total",
        n,
        sum(r.unique for r in rows),
        mean("words"),
        mean("jaccard"),
        mean("levenshtein"),
        mean("new_tokens"),
        sum(r.register for r in rows),
        sum(r.verb_changed for r in rows),
    )


def coverage_markdown(rows: list[CoverageRow]) -> str:
    lines = [
        "| Base instruction | Var. | Uniq. | Words | Jacc. | Lev. | New | Reg. | Verb |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in [*rows, coverage_total(rows)]:
        lines.append(
            f"| {r.instruction} | {r.variants} | {r.unique} | {r.words:.2f} | {r.jaccard:.2f} | "
            f"{r.levenshtein:.2f} | {r.new_tokens:.2f} | {r.register} | {r.verb_changed} |"
        )
    return "\n".join(lines)
