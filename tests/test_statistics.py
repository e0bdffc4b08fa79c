"""The statistics layer reproduces the paper's own intervals and tests from its published counts."""

import math
import tomllib
from pathlib import Path

import pytest

from lerobot_cotinyvla.envs.libero_plus import AXES
from lerobot_cotinyvla.report.statistics import (
    difference_interval,
    load_published_results,
    mcnemar_exact,
    wilson_interval,
)

PUBLISHED = load_published_results()
LIBERO_PLUS = {m["name"]: m for m in PUBLISHED["libero_plus"]["methods"]}


def percent(fraction: float, places: int) -> float:
    return round(100 * fraction, places)


def test_wilson_reproduces_every_interval_the_paper_prints():
    entries = [(m["name"], suite, r) for m in LIBERO_PLUS.values() for suite, r in m["suites"].items()]
    mismatches = [
        (name, suite, [percent(x, 1) for x in wilson_interval(r["successes"], r["episodes"])], r["wilson_95"])
        for name, suite, r in entries
        if [percent(x, 1) for x in wilson_interval(r["successes"], r["episodes"])] != r["wilson_95"]
    ]
    assert len(entries) == 48 and not mismatches
    closed_loop = PUBLISHED["closed_loop"]
    everything = closed_loop["suites"]["all"]
    assert (everything["successes"], everything["episodes"]) == (79, 80)
    assert [percent(x, 1) for x in wilson_interval(79, 80)] == closed_loop["wilson_95_all"] == [93.3, 99.8]


def test_wilson_at_the_edges_stays_inside_the_unit_interval():
    low, high = wilson_interval(2181, 2402)
    assert (percent(low, 1), percent(high, 1)) == (89.6, 91.9)
    low, high = wilson_interval(20, 20)
    assert high == 1.0 and low == pytest.approx(20 / (20 + 1.959963984540054**2))  # n / (n + z^2) at n of n
    low, high = wilson_interval(0, 20)
    assert low == pytest.approx(0.0, abs=1e-12) and high == pytest.approx(1 - 20 / (20 + 1.959963984540054**2))
    for n in range(1, 400):  # unclamped, 9/9 would end at 1 + 2e-16 and 0/61 start just below 0
        assert wilson_interval(0, n)[0] >= 0.0 and wilson_interval(n, n)[1] <= 1.0
    assert wilson_interval(19, 20, confidence=0.99)[0] < wilson_interval(19, 20)[0]


def test_difference_interval_agrees_with_the_papers_margins_at_its_counts():
    rows = PUBLISHED["libero_plus"]["margins"]["rows"]
    assert len(rows) == 4
    for row in rows:
        ours = LIBERO_PLUS["CoTinyVLA"]["suites"][row["suite"]]
        assert ours["success_rate"] == row["success_rate"]
        assert LIBERO_PLUS[row["baseline"]]["suites"][row["suite"]]["success_rate"] == row["baseline_success_rate"]
        n = ours["episodes"]
        # CoTinyVLA's own count against the baseline's printed percentage, as the paper computed them. The paper's
        # unpooled normal interval and the hybrid score one agree where the normal approximation holds: thousands
        # of episodes at 70-91%.
        diff, low, high = difference_interval(ours["successes"], n, row["baseline_success_rate"] / 100 * n, n)
        assert percent(diff, 2) == row["margin"], row
        assert [percent(low, 2), percent(high, 2)] == pytest.approx(row["interval_95"], abs=0.011), row


@pytest.mark.parametrize(
    ("counts", "interval"),
    [  # Newcombe (1998), Statistics in Medicine 17:873-890, Table II, method 10, to the four decimals it prints
        ((56, 70, 48, 80), (0.0524, 0.3339)),
        ((9, 10, 3, 10), (0.1705, 0.8090)),
        ((6, 7, 2, 7), (0.0582, 0.8062)),
        ((5, 56, 0, 29), (-0.0381, 0.1926)),
        ((0, 10, 0, 20), (-0.1611, 0.2775)),
        ((10, 10, 0, 20), (0.6791, 1.0000)),
        ((10, 10, 0, 10), (0.6075, 1.0000)),
    ],
)
def test_difference_interval_is_newcombes_hybrid_score_interval(counts, interval):
    s1, n1, s2, n2 = counts
    diff, low, high = difference_interval(s1, n1, s2, n2)
    assert diff == pytest.approx(s1 / n1 - s2 / n2)
    assert (round(low, 4), round(high, 4)) == interval


def score_bounds(successes: float, trials: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson's bounds as the rates p where the score statistic |p_hat - p| / sqrt(p(1-p)/n) is z: the two roots of
    (1 + z^2/n) p^2 - (2 p_hat + z^2/n) p + p_hat^2 = 0 (independent of wilson_interval's closed form)."""
    p_hat, z2n = successes / trials, z * z / trials
    a, b, c = 1 + z2n, -(2 * p_hat + z2n), p_hat * p_hat
    root = math.sqrt(b * b - 4 * a * c)
    return (-b - root) / (2 * a), (-b + root) / (2 * a)


def test_difference_interval_at_four_of_four_against_97_percent_of_500_has_the_runs_width():
    diff, low, high = difference_interval(4, 4, 0.97 * 500, 500)
    run_low, _ = score_bounds(4, 4)  # the run's upper bound is 1: all four succeeded
    base_low, base_high = score_bounds(485, 500)
    assert run_low == pytest.approx(4 / (4 + 1.959963984540054**2))  # n / (n + z^2) at n of n, by hand
    expected_low = 0.03 - math.sqrt((1 - run_low) ** 2 + (base_high - 0.97) ** 2)
    expected_high = 0.03 + (0.97 - base_low)  # Newcombe's high bound: the run's rate has no room above 1
    assert (diff, low, high) == pytest.approx((0.03, expected_low, expected_high), abs=1e-12)
    # Four episodes cannot tell 100% from 97%, nor from a policy at 60-70%: the interval spans those differences,
    # where the unpooled normal interval's 0.03 +/- 0.015 (the baseline's width alone) excludes every one of them.
    assert low < -0.3 < 0 < high < 0.1


@pytest.mark.parametrize(
    ("b", "c", "p"),
    [
        (1, 9, 2 * (1 + 10) / 2**10),  # 2 * sum_{k<=1} C(10, k) / 2^10 = 0.021484375
        (9, 1, 0.021484375),
        (2, 10, 2 * (1 + 12 + 66) / 2**12),
        (0, 5, 2 / 2**5),
        (0, 6, 2 / 2**6),
        (3, 3, 1.0),
        (0, 0, 1.0),
        (1, 0, 1.0),
    ],
)
def test_mcnemar_exact_matches_hand_computed_binomial_tails(b, c, p):
    assert mcnemar_exact(b, c) == p


def test_mcnemar_exact_reproduces_the_papers_intervention_p_values():
    interventions = PUBLISHED["interventions"]
    episodes = interventions["pooled_episodes"]
    rows = [r for r in interventions["rows"] if r["p"] is not None]
    assert len(rows) == 9 and interventions["rows"][0]["success_rate"]["pooled"] == 100.0
    for row in rows:
        # The reference solves all 40 episodes, so every discordant episode is one the intervention lost: c = 0.
        b = episodes - round(row["success_rate"]["pooled"] / 100 * episodes)
        p = mcnemar_exact(b, 0)
        assert p < 0.001 if row["p"] == "<0.001" else round(p, 2) == float(row["p"]), (row["name"], b, p)


@pytest.mark.parametrize(
    ("call", "argument"),
    [
        (lambda: wilson_interval(1, 0), "trials"),
        (lambda: wilson_interval(1, -5), "trials"),
        (lambda: wilson_interval(-1, 10), "successes"),
        (lambda: wilson_interval(11, 10), "successes"),
        (lambda: wilson_interval(math.nan, 10), "successes"),
        (lambda: wilson_interval(5, 10, confidence=1.0), "confidence"),
        (lambda: difference_interval(5, 0, 3, 10), "n1"),
        (lambda: difference_interval(5, 10, 3, 0), "n2"),
        (lambda: difference_interval(12, 10, 3, 10), "s1"),
        (lambda: difference_interval(5, 10, -1, 10), "s2"),
        (lambda: difference_interval(5, 10, 3, 10, confidence=0.0), "confidence"),
        (lambda: mcnemar_exact(-1, 3), "b"),
        (lambda: mcnemar_exact(2, -3), "c"),
        (lambda: mcnemar_exact(1.5, 2), "b"),
    ],
)
def test_bad_input_names_the_argument(call, argument):
    with pytest.raises(ValueError, match=rf"^{argument}: expected "):
        call()


def test_published_results_are_sourced_and_consistent():
    for section in ("libero", "libero_plus"):
        for method in PUBLISHED[section]["methods"]:
            assert method["source"].startswith("cotinyvla-paper.tex, Table"), method["name"]
            assert method.get("ours") or "citation" in method, method["name"]
    uncited = {
        (m["name"], m["params"]) for m in PUBLISHED["libero"]["methods"] if "citation" in m and not m["citation"]
    }
    assert uncited == {  # rows the paper prints without a \citep of their own
        ("NanoVLA-R", "296M"),
        ("SmolVLA", "0.45B"),
        ("RD-VLA (Fixed)", "0.5B"),
        ("NanoVLA-L", "520M"),
        ("SwiftVLA + 4D", "1.65B"),
        ("SmolVLA", "2.25B"),
    }
    assert all(m["citation"] for m in LIBERO_PLUS.values() if not m.get("ours"))
    for method in LIBERO_PLUS.values():  # each count rounds to the rate the paper prints next to it
        for suite, r in method["suites"].items():
            assert percent(r["successes"] / r["episodes"], 1) == r["success_rate"], (method["name"], suite)
    ours = next(m for m in PUBLISHED["libero"]["methods"] if m.get("ours"))
    rates = [ours["success_rate"][s] for s in PUBLISHED["suites"]]
    standard = PUBLISHED["libero"]  # the protocol `cotinyvla report` holds a run to before it prints margins
    assert (standard["tasks_per_suite"], standard["trials_per_task"]) == (10, 50)
    assert ours["episodes"] == dict.fromkeys(PUBLISHED["suites"], 500)
    assert round(sum(rates) / 4, 1) == ours["success_rate"]["average"] == 97.5


def test_every_published_libero_plus_row_has_the_seven_axes_in_the_papers_order():
    rows = {(m["name"], suite): list(r["axes"]) for m in LIBERO_PLUS.values() for suite, r in m["suites"].items()}
    assert {key: axes for key, axes in rows.items() if axes != list(AXES)} == {}


def test_published_results_ship_as_package_data():
    pyproject = tomllib.loads((Path(__file__).parents[1] / "pyproject.toml").read_text())
    assert "report/published_results.json" in pyproject["tool"]["setuptools"]["package-data"]["lerobot_cotinyvla"]
