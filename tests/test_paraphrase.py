"""The 800-paraphrase set: counts, determinism, statistics near the paper's, executability."""

import pytest

from lerobot_cotinyvla.data.paraphrase import (
    coverage,
    coverage_total,
    is_executable,
    libero_instructions,
    paraphrase_set,
    paraphrases_for,
)


@pytest.fixture(scope="module")
def instructions():
    return libero_instructions()


@pytest.fixture(scope="module")
def paraphrases(instructions):
    return paraphrase_set(instructions, seed=42)


def test_forty_instructions_twenty_distinct_paraphrases_each(instructions, paraphrases):
    assert len(instructions) == len(set(instructions)) == 40
    assert all(len(set(p)) == 20 for p in paraphrases.values())
    assert sum(len(p) for p in paraphrases.values()) == 800
    assert all(instruction not in p for instruction, p in paraphrases.items())


def test_the_set_is_deterministic_for_a_seed(instructions):
    assert paraphrases_for(instructions[5], seed=42) == paraphrases_for(instructions[5], seed=42)
    assert paraphrases_for(instructions[5], seed=42) != paraphrases_for(instructions[5], seed=7)


def test_statistics_are_near_the_papers_totals(paraphrases):
    total = coverage_total([coverage(i, p) for i, p in paraphrases.items()])
    assert total.unique == 800
    assert 0.40 <= total.jaccard <= 0.52  # paper: 0.44
    assert 0.55 <= total.levenshtein <= 0.65  # paper: 0.60
    assert 3.3 <= total.new_tokens <= 4.4  # paper: 3.84
    assert 100 <= total.register <= 170  # paper: about one in six
    assert total.verb_changed >= 780  # paper: nearly all


def test_every_paraphrase_keeps_the_objects_of_its_instruction(paraphrases):
    assert all(is_executable(i, p) for i, ps in paraphrases.items() for p in ps)


@pytest.mark.parametrize(
    ("base", "paraphrase", "executable"),
    [
        ("put the bowl on the stove", "set the bowl on the cooktop", True),
        ("put the bowl on the stove", "set the bowl on the table", False),
        (
            "pick up the black bowl next to the ramekin and place it on the plate",
            "grab the dark bowl beside the ramekin and set it on the plate",
            True,
        ),
        (
            "pick up the black bowl next to the ramekin and place it on the plate",
            "grab the bowl beside the ramekin and set it on the plate",
            False,
        ),  # which bowl?
        (
            "put the white mug on the left plate and put the yellow and white mug on the right plate",
            "place the white cup on the left-hand plate and set the yellow and white mug on the right plate",
            True,
        ),
    ],
)
def test_the_object_check_tells_executable_from_not(base, paraphrase, executable):
    assert is_executable(base, paraphrase) is executable
