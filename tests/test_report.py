"""`cotinyvla report` wires lerobot-eval's per-episode successes into the paper's statistics, and refuses bad input.

Every run here is an ``eval_info.json`` in lerobot-eval's own format, with success counts chosen in the test;
the expected numbers are computed from those counts with the statistics layer, which test_statistics checks
against the paper.
"""

import csv
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lerobot_cotinyvla.eval.episode_records import RECORDS_FILE, EpisodeOutcome, episode_record
from lerobot_cotinyvla.eval.run_folder import RECORDS_FOLDER
from lerobot_cotinyvla.report.files import REPORT_FILES, report_markdown, write_report
from lerobot_cotinyvla.report.report import build_report, libero_baselines
from lerobot_cotinyvla.report.runs import load_run
from lerobot_cotinyvla.report.statistics import difference_interval, mcnemar_exact, wilson_interval
from tests.support.eval_outputs import write_eval_info

COTINYVLA = str(Path(sys.executable).with_name("cotinyvla"))

# (suite, task_id) -> successes of its episodes, episode k being init state k.
COUNTS = {("libero_spatial", 0): (9, 10), ("libero_spatial", 1): (7, 10), ("libero_spatial", 2): (10, 10)}
COUNTS |= {("libero_10", 0): (4, 10), ("libero_10", 1): (6, 10)}


def outcomes(successes: int, episodes: int) -> list[bool]:
    return [True] * successes + [False] * (episodes - successes)


@pytest.fixture
def run(tmp_path) -> Path:
    return write_eval_info(tmp_path / "run", {task: outcomes(*counts) for task, counts in COUNTS.items()})


def percents(*fractions: float, places: int = 1) -> list[float]:
    return [round(100 * f, places) for f in fractions]


def expected_row(suite, task_id, successes: int, episodes: int) -> dict:
    return {
        "suite": suite,
        "task_id": task_id,
        "successes": successes,
        "episodes": episodes,
        "rate": round(100 * successes / episodes, 1),
        "wilson": percents(*wilson_interval(successes, episodes)),
    }


def test_success_tables_give_every_task_suite_and_the_run_its_count_and_wilson_interval(run, tmp_path):
    # in the tables' order: a suite's tasks, then the suite; LIBERO's suites in the paper's order; then the run
    spatial, long = (
        [(t, c) for (suite, t), c in COUNTS.items() if suite == name] for name in ("libero_spatial", "libero_10")
    )
    expected = [expected_row("libero_spatial", task_id, *counts) for task_id, counts in spatial]
    expected += [expected_row("libero_spatial", "all", 26, 30)]
    expected += [expected_row("libero_10", task_id, *counts) for task_id, counts in long]
    expected += [expected_row("libero_10", "all", 10, 20), expected_row("all", "all", 36, 50)]
    write_report(build_report([str(run)], baselines=["SwiftVLA"]), tmp_path / "out")

    with open(tmp_path / "out" / "report.csv", newline="") as file:
        csv_rows = list(csv.DictReader(file))
    json_rows = json.loads((tmp_path / "out" / "report.json").read_text())["success"]
    assert {r["run"] for r in csv_rows} == {r["run"] for r in json_rows} == {str(run)}
    from_csv = [
        {
            "suite": r["suite"],
            "task_id": r["task_id"] if r["task_id"] == "all" else int(r["task_id"]),
            "successes": int(r["successes"]),
            "episodes": int(r["episodes"]),
            "rate": float(r["rate"]),
            "wilson": [float(r["wilson_low"]), float(r["wilson_high"])],
        }
        for r in csv_rows
    ]
    from_json = [
        {
            **{k: r[k] for k in ("suite", "task_id", "successes", "episodes", "rate")},
            "wilson": [r["wilson_low"], r["wilson_high"]],
        }
        for r in json_rows
    ]
    assert from_csv == from_json == expected
    assert expected_row("libero_spatial", "all", 26, 30)["wilson"] == [70.3, 94.7]  # the Wilson formula, not Wald


# The standard LIBERO table's protocol (tab:standard): 10 tasks per suite, 50 trials each, episode k from init state k.
TASKS, TRIALS = 10, 50
# A run by that protocol on two suites: every Spatial episode succeeds, Long task t succeeds 50 - 2t times.
COMPLETE = {("libero_spatial", t): outcomes(TRIALS, TRIALS) for t in range(TASKS)}
COMPLETE |= {("libero_10", t): outcomes(TRIALS - 2 * t, TRIALS) for t in range(TASKS)}


def write_records(folder: Path, per_task: dict[tuple[str, int], list[bool]], start=lambda task_id, k: (task_id, k)):
    """The episode records `--env.records_dir` writes beside the run's eval_info.json, without chunks; ``start``
    gives the (task, init state) that episode k of a task started from."""
    records = []
    for (suite, task_id), successes in per_task.items():
        for k, success in enumerate(successes):
            init_task, init_state = start(task_id, k)
            outcome = EpisodeOutcome(suite, task_id, "a task", k, init_state, 7, success, 24, None, init_task)
            records.append(json.dumps(episode_record(outcome, [], [])))
    (folder / RECORDS_FOLDER).mkdir()
    (folder / RECORDS_FOLDER / RECORDS_FILE).write_text("\n".join(records) + "\n")


@pytest.fixture
def complete_run(tmp_path) -> Path:
    return write_eval_info(tmp_path / "complete", COMPLETE)


def margins_section(markdown: str) -> list[str]:
    """The lines of the report's margins section after its heading, up to the next section."""
    lines = markdown.splitlines()
    start = lines.index("## Margins over the paper's standard LIBERO table") + 1
    end = next((i for i in range(start, len(lines)) if lines[i].startswith("## ")), len(lines))
    return [line for line in lines[start:end] if line]


def test_a_protocol_complete_run_gets_margins_against_the_printed_rate_of_500_episodes(complete_run):
    report = build_report([str(complete_run)], baselines=["SwiftVLA"])
    assert report.no_margins == []
    spatial, long = (next(m for m in report.margins if m.suite == suite) for suite in ("libero_spatial", "libero_10"))
    swiftvla = {"libero_spatial": 97.0, "libero_10": 88.4}  # tab:standard
    assert (spatial.baseline, spatial.baseline_rate, long.baseline_rate) == ("SwiftVLA", *swiftvla.values())
    long_successes = sum(TRIALS - 2 * t for t in range(TASKS))
    for margin, successes in ((spatial, TASKS * TRIALS), (long, long_successes)):
        rate = swiftvla[margin.suite]
        expected = difference_interval(successes, TASKS * TRIALS, rate / 100 * TASKS * TRIALS, TASKS * TRIALS)
        assert [margin.margin, margin.low, margin.high] == percents(*expected, places=2), margin.suite
    assert spatial.margin == 3.0 and spatial.low < spatial.margin < spatial.high  # 500 of 500 keeps its width
    cells = [line for line in margins_section(report_markdown(report)) if line.startswith("| SwiftVLA |")]
    assert cells == [
        f"| SwiftVLA | 97.0: +3.00 [{spatial.low:+.2f}, {spatial.high:+.2f}] | 88.4: {long.margin:+.2f} "
        f"[{long.low:+.2f}, {long.high:+.2f}] |"
    ]


def test_a_quickstart_like_run_prints_no_margins_and_one_line_saying_why(tmp_path):
    # The quickstart's evaluation: libero_spatial tasks 0 and 2, two episodes each from init states 0 and 1, all solved.
    per_task = {("libero_spatial", 0): [True, True], ("libero_spatial", 2): [True, True]}
    run = write_eval_info(tmp_path / "quickstart", per_task)
    write_records(run, per_task)
    write_report(build_report([str(run)]), tmp_path / "out")
    section = margins_section((tmp_path / "out" / "report.md").read_text())
    assert len(section) == 1, section
    (line,) = section
    assert line.startswith(f"- {run}, libero_spatial: no margins")
    assert "2 of its 10 tasks" in line and "2 trials per task, not 50" in line and "init state k (first" not in line
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["margins"] == [] and [m["suite"] for m in report["no_margins"]] == ["libero_spatial"]


@pytest.mark.parametrize(
    ("how", "reason"),
    [
        ("task 9 missing", "9 of its 10 tasks"),
        ("task 4 one trial short", "49 to 50 trials per task, not 50"),
        (
            "task 3 from init state k + 1",
            "50 of 500 episodes not from their task's init state k (first: task 3 "
            "episode 0 from task 3's init state 1)",
        ),
        (
            "task 5 from task 6's init states",
            "50 of 500 episodes not from their task's init state k (first: task 5 "
            "episode 0 from task 6's init state 0)",
        ),
    ],
)
def test_a_run_off_the_protocol_in_one_condition_gets_the_reason_instead_of_margins(tmp_path, how, reason):
    per_task = {task: successes for task, successes in COMPLETE.items() if task[0] == "libero_spatial"}
    if how == "task 9 missing":
        del per_task["libero_spatial", 9]
    elif how == "task 4 one trial short":
        per_task["libero_spatial", 4] = per_task["libero_spatial", 4][:-1]
    run = write_eval_info(tmp_path / "run", per_task)

    def start(task_id: int, k: int) -> tuple[int, int]:
        if how == "task 3 from init state k + 1" and task_id == 3:
            return task_id, k + 1
        return (6 if how == "task 5 from task 6's init states" and task_id == 5 else task_id), k

    write_records(run, per_task, start)
    report = build_report([str(run)], baselines=["SwiftVLA"])
    assert report.margins == []
    assert [(m.suite, m.reason) for m in report.no_margins] == [("libero_spatial", reason)]
    assert margins_section(report_markdown(report)) == [
        f"- {run}, libero_spatial: no margins, as the run does not follow the table's protocol "
        f"(all 10 tasks, 50 trials each, episode k from init state k): {reason}."
    ]


def test_default_baselines_are_every_method_with_a_number_for_the_suite(complete_run):
    report = build_report([str(complete_run)])
    table = {b.name: b.success_rate for b in libero_baselines()}
    for suite in ("libero_spatial", "libero_10"):
        compared = {m.baseline for m in report.margins if m.suite == suite}
        assert compared == {name for name, rates in table.items() if rates[suite] is not None}
    assert "GraspVLA" not in {m.baseline for m in report.margins if m.suite == "libero_spatial"}  # null there
    assert "GraspVLA" in {m.baseline for m in report.margins if m.suite == "libero_10"}
    assert "CoTinyVLA" in compared  # the paper's own row: a reproduction reads its gap to the printed number


def test_a_name_the_table_lists_at_several_sizes_picks_them_all():
    names = [b.name for b in libero_baselines(["SmolVLA"])]
    assert names == ["SmolVLA (0.24B)", "SmolVLA (0.45B)", "SmolVLA (2.25B)"]
    assert [b.name for b in libero_baselines(["SmolVLA (0.45B)"])] == ["SmolVLA (0.45B)"]


def test_an_unknown_baseline_is_an_error_listing_the_known_names(run):
    with pytest.raises(ValueError, match=r"--baselines: unknown 'NoSuchVLA'.*SwiftVLA"):
        build_report([str(run)], baselines=["SwiftVLA", "NoSuchVLA"])


def paired_runs(tmp_path, drop_last_intervention_episode: bool = False) -> tuple[Path, Path]:
    """Reference and intervention on the same 20 episodes: b = 1 (episode 0), c = 9 (episodes 3 to 11)."""
    reference = [True] * 3 + [False] * 9 + [True] * 8
    intervention = [False] + [True] * 19
    tasks = [("libero_spatial", 4), ("libero_10", 7)]
    ref = {task: reference[10 * i : 10 * i + 10] for i, task in enumerate(tasks)}
    other = {task: intervention[10 * i : 10 * i + 10] for i, task in reversed(list(enumerate(tasks)))}
    if drop_last_intervention_episode:
        other[("libero_10", 7)] = other[("libero_10", 7)][:-1]
    # lerobot-eval lists tasks in the order they finish; matching must not depend on it
    return write_eval_info(tmp_path / "reference", ref), write_eval_info(tmp_path / "intervention", other)


def test_paired_comparison_counts_discordant_episodes_and_gives_the_exact_mcnemar_p(tmp_path):
    reference, intervention = paired_runs(tmp_path)
    paired = build_report([str(reference), str(intervention)], paired=(str(reference), str(intervention))).paired
    assert (paired.episodes, paired.reference_successes, paired.intervention_successes) == (20, 11, 19)
    assert (paired.b, paired.c) == (1, 9)
    assert paired.p_value == mcnemar_exact(1, 9) == 0.021484375


def test_paired_runs_on_different_episodes_are_an_error_naming_one(tmp_path):
    reference, intervention = paired_runs(tmp_path, drop_last_intervention_episode=True)
    with pytest.raises(ValueError, match=f"only in {re.escape(str(reference))}.*libero_10 task 7 episode 9"):
        build_report([str(reference), str(intervention)], paired=(str(reference), str(intervention)))


def test_a_paired_run_must_be_one_of_the_runs(tmp_path):
    reference, intervention = paired_runs(tmp_path)
    with pytest.raises(ValueError, match=f"--paired: {re.escape(str(intervention))} is not one of the RUNs"):
        build_report([str(reference)], paired=(str(reference), str(intervention)))


def malform(info: dict, how: str) -> None:
    task = info["per_task"][1]
    if how == "no per_task":
        del info["per_task"]
    elif how == "no successes":
        del task["metrics"]["successes"]
    elif how == "successes as numbers":
        task["metrics"]["successes"] = [int(s) for s in task["metrics"]["successes"]]
    elif how == "a task twice":
        info["per_task"].append(task)
    elif how == "zero episodes":
        task["metrics"]["successes"] = []
    elif how == "cut short":
        task["metrics"]["successes"] = task["metrics"]["successes"][:-1]


@pytest.mark.parametrize(
    ("how", "field"),
    [
        ("no per_task", "per_task: expected a non-empty list"),
        ("no successes", "per_task[1].metrics.successes: expected a non-empty list"),
        ("successes as numbers", "per_task[1].metrics.successes: expected true/false per episode, got 1"),
        ("a task twice", "per_task[5]: task libero_spatial 1 is listed twice"),
        ("zero episodes", "per_task[1].metrics.successes: expected a non-empty list"),
        ("cut short", "per_group.libero_spatial.n_episodes is 30, but per_task lists 29"),
    ],
)
def test_a_malformed_eval_info_is_an_error_naming_the_file_and_field(run, how, field):
    file = run / "eval_info.json"
    info = json.loads(file.read_text())
    malform(info, how)
    file.write_text(json.dumps(info))
    with pytest.raises(ValueError) as error:
        load_run(run)
    assert str(error.value).startswith(f"{file}: {field}")


def test_a_missing_eval_info_is_an_error_naming_the_file(tmp_path):
    (tmp_path / "nothing").mkdir()
    with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'nothing' / 'eval_info.json'}: no such file")):
        load_run(tmp_path / "nothing")


def test_writing_replaces_the_report_files_and_leaves_everything_else(run, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("a user's file")
    (out / "report.md").write_text("an older report")
    paths = write_report(build_report([str(run)], baselines=["SwiftVLA"]), out)
    assert paths == [out / name for name in REPORT_FILES]
    assert sorted(p.name for p in out.iterdir()) == sorted([*REPORT_FILES, "notes.txt"])  # no staging files left
    assert (out / "notes.txt").read_text() == "a user's file"
    assert (out / "report.md").read_text().startswith("# Success report")
    assert (out / "success_vs_baselines.png").read_bytes().startswith(b"\x89PNG")


def test_a_failed_write_leaves_the_previous_file_whole_and_no_staging_file(run, tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.md").write_text("an older report")

    def full_disk(source, target):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", full_disk)
    with pytest.raises(OSError, match="No space left"):
        write_report(build_report([str(run)], baselines=["SwiftVLA"]), out)
    assert [p.name for p in out.iterdir()] == ["report.md"]
    assert (out / "report.md").read_text() == "an older report"


def test_cli_writes_the_four_files_and_prints_the_markdown(tmp_path):
    reference, intervention = paired_runs(tmp_path)
    out = tmp_path / "out"
    command = [COTINYVLA, "report", str(reference), str(intervention), "--out", str(out)]
    command += ["--paired", str(reference), str(intervention), "--baselines", "SwiftVLA", "pi_0.5"]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert all((out / name).is_file() for name in REPORT_FILES)
    assert result.stdout.startswith("# Success report") and "| 1 | 9 | 0.02148 |" in result.stdout
    assert result.stdout.rstrip().splitlines()[-4:] == [str(out / name) for name in REPORT_FILES]


def test_cli_reports_a_malformed_file_in_one_line_without_traceback(run, tmp_path):
    (run / "eval_info.json").write_text(json.dumps({"per_group": {}, "overall": {}}))
    result = subprocess.run(
        [COTINYVLA, "report", str(run), "--out", str(tmp_path / "out")], capture_output=True, text=True
    )
    assert result.returncode == 2
    assert result.stderr.splitlines() == [
        f"cotinyvla report: error: {run / 'eval_info.json'}: per_task: expected a non-empty list of tasks, got None"
    ]
    assert not (tmp_path / "out").exists()  # nothing written before every run is read


def forward_profile_file(folder: Path) -> Path:
    """A `cotinyvla bench --what profile` JSON: its forward_profile rows as forward_profile() writes them."""
    rows = [
        {"input": "8+8", "tokens": 900, "forward_ms": 276.0, "peak_gib": None},
        {"input": "4+4", "tokens": 470, "forward_ms": 150.0, "peak_gib": None},
    ]
    path = folder / "profile.json"
    path.write_text(json.dumps({"model": "full", "forward_profile": rows}))
    return path


def test_runs_of_input_configurations_are_placed_at_their_forward_time(tmp_path):
    full = write_eval_info(tmp_path / "full", {("libero_spatial", 0): outcomes(9, 10)})
    four = write_eval_info(tmp_path / "four", {("libero_spatial", 0): outcomes(6, 10)})
    profile = forward_profile_file(tmp_path)
    report = build_report(
        [str(full), str(four)], forward_profile=str(profile), input_configs={str(full): "8+8", str(four): "4+4"}
    )
    assert [(p.input, p.forward_ms, p.tokens, p.successes, p.episodes) for p in report.speed] == [
        ("8+8", 276.0, 900, 9, 10),
        ("4+4", 150.0, 470, 6, 10),
    ]
    assert [report.speed[1].wilson_low, report.speed[1].wilson_high] == percents(*wilson_interval(6, 10))
    written = write_report(report, tmp_path / "out")
    assert written[-1].name == "accuracy_vs_forward_time.png" and written[-1].stat().st_size > 5000
    assert "## Accuracy against forward time" in (tmp_path / "out" / "report.md").read_text()


@pytest.mark.parametrize(
    ("configs", "message"),
    [
        ({"elsewhere": "8+8"}, "elsewhere is not one of the RUNs ({run})"),
        ({"{run}": "2+2"}, "{run}=2+2: the profile has 8+8, 4+4"),
    ],
)
def test_an_input_configuration_the_runs_or_profile_lack_is_an_error(tmp_path, configs, message):
    run = str(write_eval_info(tmp_path / "run", {("libero_spatial", 0): outcomes(9, 10)}))
    configs = {name.format(run=run): config for name, config in configs.items()}
    with pytest.raises(ValueError, match=re.escape(message.format(run=run))):
        build_report([run], forward_profile=str(forward_profile_file(tmp_path)), input_configs=configs)


def test_cli_takes_each_runs_input_configuration(tmp_path):
    run = write_eval_info(tmp_path / "run", {("libero_spatial", 0): outcomes(9, 10)})
    command = [COTINYVLA, "report", str(run), "--out", str(tmp_path / "out")]
    profile = ["--forward-profile", str(forward_profile_file(tmp_path)), "--input-config", f"{run}=4+4"]
    result = subprocess.run([*command, *profile], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert "| 4+4 | 470 | 150.0 | 90.0 |" in result.stdout
    result = subprocess.run([*command, "--input-config", f"{run}=4+4"], capture_output=True, text=True)
    assert result.returncode == 2 and "--forward-profile and --input-config go together" in result.stderr
