"""The instruction decides, measured: four policies from one libero_goal recording, told the same scene three things.

libero_goal's tasks share one scene. Three of them carry the same bowl to three places: the plate (task 8), the
stove (1) and the top of the cabinet (4); only the instruction and the goal predicate tell them apart. The
scripted expert records each from init states 0-3 (one clean and two DART episodes each: 36 episodes, 64x64
cameras), the rule teacher labels them, and each policy trains on that recording with `lerobot-train`:

- ``cotinyvla``: the quickstart's CPU preset (`quickstart.train_command`): PLAN and THINK, paraphrases at p=0.8;
- ``cot_off``: the same without the PLAN and THINK spans (`--policy.use_plan=false --policy.use_think=false`,
  the paper's "No CoT distillation" ablation);
- ``paraphrases_off``: the same without the paraphrase swap (`--policy.paraphrase_prob=0.0`);
- ``act``: LeRobot's ACT as `benchmarks/closed_loop_peer.py` trains it. It reads no language: from one start it
  does one thing whatever it is told, so it is the control, bounded near one success per start.

Every evaluation runs from init states 4-7, which the recording never used (`--env.first_episode=4`), in LeRobot's
`eval_policy_all` on `--env.type=cotinyvla_libero` with LeRobot's step budget for the suite (what
`lerobot-eval` runs, `closed_loop_evaluation.evaluate_checkpoint`), under these conditions:

- ``own``: each task from its own init states, told its own instruction;
- ``swapped``: each task from the next task's init states (plate from stove's, stove from cabinet's, cabinet
  from plate's), told its own instruction and judged by its own goal predicate;
- ``held_out_paraphrase`` and ``politeness``: the paper's instruction interventions
  (`--policy.test_time_intervention`), on the episodes of ``own``;
- ``given_plan``: the PLAN span holds the recording's PLAN of the next task (a contradictory one), and
  ``empty_plan`` an empty one, on the episodes of ``own``.

A condition a policy cannot take is not run (no PLAN to replace without CoT; no words for ACT to read).

    .venv/bin/python benchmarks/language_benchmark.py OUT --policy cotinyvla    # one policy; about an hour
    .venv/bin/python benchmarks/language_benchmark.py OUT --policy act
    .venv/bin/python benchmarks/language_benchmark.py --table                   # redraw the table
    # the plumbing: --policy cotinyvla --steps 2 --held-out 1 --eval-max-steps 9 --results /tmp/language

OUT holds the recording (made by the first policy's run, checked by the later ones), each policy's training
folder and evaluations. Each run appends its row (per-episode outcomes, training steps and minutes, machine,
versions, commit, command) to ``RESULTS/language_benchmark_cpu.json`` (default benchmarks/results) and redraws
``language_benchmark_cpu.md`` from the newest row of each policy: success with Wilson 95% intervals, exact
McNemar tests where episodes pair (an intervention against ``own`` of the same policy; a policy against
``cotinyvla`` on the same condition), and the paper's numbers beside them.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from datetime import UTC, datetime
from pathlib import Path

import lerobot
from closed_loop_peer import act_command
from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

from lerobot_cotinyvla.atomic_files import replace_atomically
from lerobot_cotinyvla.bench.report import environment
from lerobot_cotinyvla.closed_loop_evaluation import evaluate_checkpoint
from lerobot_cotinyvla.data.cot_columns import CoTLabelIndex
from lerobot_cotinyvla.envs.libero import suite_instructions
from lerobot_cotinyvla.quickstart import QUICKSTART_EXPERT, prepare_quickstart_data, run_training, train_command
from lerobot_cotinyvla.report.statistics import mcnemar_exact, wilson_interval

SUITE = "libero_goal"
TASKS = [8, 1, 4]  # the bowl on the plate, on the stove, on top of the cabinet
PLACE = {8: "plate", 1: "stove", 4: "cabinet"}  # the word of each task's place in its PLAN and THINKs
NEXT_TASK = dict(zip(TASKS, TASKS[1:] + TASKS[:1], strict=True))
TRAINED_INIT_STATES, HELD_OUT_INIT_STATES = 4, 4
RECORDED_STEPS, NOISY_REPEATS, IMAGE_SIZE, BATCH_SIZE = 300, 2, 64, 8
# The quickstart's expert grips the bowl 1 cm above its origin. From the plate task's init states 1 and 2 its
# fingers close there on the rim without lifting the bowl; 9 mm solves init states 0-7 of all three tasks in
# as many steps as before (benchmarks/results/language_benchmark_cpu.md), and lower it stalls on the bowl.
EXPERT = replace(QUICKSTART_EXPERT, bowl_grasp_height=0.009)

POLICIES = {
    "cotinyvla": ("CoTinyVLA (PLAN + THINK, paraphrases)", ()),
    "cot_off": ("CoT off", ("--policy.use_plan=false", "--policy.use_think=false")),
    "paraphrases_off": ("paraphrases off", ("--policy.paraphrase_prob=0.0",)),
    "act": ("LeRobot's ACT (reads no language)", None),
}
# 15000 steps: CoTinyVLA's release on the plate is learnt by then (12/12 own, against 9/12 at 10000), in 41 minutes
# on 2 cores, inside the 45-minute budget of one configuration (results/language_benchmark_cpu.md). ACT's 1500
# steps fill that budget.
DEFAULT_STEPS = {"cotinyvla": 15000, "cot_off": 15000, "paraphrases_off": 15000, "act": 1500}
CONDITIONS = ["own", "swapped", "held_out_paraphrase", "politeness", "given_plan", "empty_plan"]
NEEDS_A_PLAN, NEEDS_WORDS = {"given_plan", "empty_plan"}, {"held_out_paraphrase", "politeness"}
# The paper's numbers for each cell, with where they stand: CoTinyVLA on LIBERO Goal (own: Table
# "standard", 500 episodes), on LIBERO-Plus Goal's Language axis (a held-out rewrite), the Goal column of the
# test-time interventions table (20 episodes), and the Language axis of the LIBERO-Plus Spatial ablations.
PAPER = {
    "cotinyvla": {
        "own": ("98.6", "tab:standard, Goal"),
        "held_out_paraphrase": ("83.7", "tab:lp-goal, Language"),
        "politeness": ("100", "tab:interventions, Goal"),
        "given_plan": ("35", "tab:interventions, Goal"),
        "empty_plan": ("40", "tab:interventions, Goal"),
    },
    "cot_off": {"held_out_paraphrase": ("83.1 (full: 86.9)", "tab:ablation, Spatial, Language")},
    "paraphrases_off": {"held_out_paraphrase": ("74.6 (full: 86.9)", "tab:ablation, Spatial, Language")},
}
RESULTS_NAME = "language_benchmark_cpu"
# A 1-minute load average above this before training: another job shared the 2 cores, so the minutes are not alone.
SHARED_LOAD = 0.5


def conditions_for(checkpoint: Path) -> list[str]:
    """The conditions the checkpoint can take: no PLAN interventions without a PLAN, no words for ACT."""
    config = json.loads((checkpoint / "config.json").read_text())
    if config["type"] != "cotinyvla":
        return ["own", "swapped"]
    return [c for c in CONDITIONS if c not in NEEDS_A_PLAN or config.get("use_plan", True)]


def task_plans(dataset: Path) -> dict[int, str]:
    """Per task, the recording's PLAN of its instruction (what `given_plan` gives the previous task)."""
    labels = CoTLabelIndex.from_dataset(dataset)
    episodes = LeRobotDatasetMetadata("local/cotinyvla_libero_demos", root=dataset).episodes
    plan_of = {
        tasks[0]: labels.labels(index, 0.0).plan
        for index, tasks in zip(episodes["episode_index"], episodes["tasks"], strict=True)
    }
    instructions = suite_instructions(SUITE)
    return {task: plan_of[instructions[task]] for task in TASKS}


def evaluate(checkpoint: Path, out: Path, condition: str, plans: dict[int, str], cap: int | None, held_out: int):
    """The condition's episodes: (task, init-state task, init state, success, steps, PLAN) of each."""
    run = dict(
        suite=SUITE,
        episodes_per_task=held_out,
        episode_length=cap,
        image_size=IMAGE_SIZE,
        trained_init_states=TRAINED_INIT_STATES,
        fast_render=True,
        first_episode=TRAINED_INIT_STATES,
    )
    if condition == "given_plan":  # one evaluation per task: each is given its own sibling's PLAN
        results = [
            evaluate_checkpoint(
                checkpoint,
                out / f"task_{task}",
                task_ids=[task],
                policy_overrides={"test_time_intervention": "given_plan", "intervention_text": plans[NEXT_TASK[task]]},
                **run,
            )
            for task in TASKS
        ]
    else:
        overrides = {"test_time_intervention": condition} if condition in NEEDS_A_PLAN | NEEDS_WORDS else None
        swapped = [NEXT_TASK[task] for task in TASKS] if condition == "swapped" else None
        results = [
            evaluate_checkpoint(
                checkpoint, out, task_ids=TASKS, init_states_from=swapped, policy_overrides=overrides, **run
            )
        ]
    return [
        {
            "task_id": e.task_id,
            "init_state_task_id": e.init_state_task_id,
            "init_state": e.init_state,
            "success": e.success,
            "plan": e.reasoning[0][0] if e.reasoning else None,
            "last_think": e.reasoning[-1][1] if e.reasoning else None,
        }
        for result in results
        for e in result.episodes
    ]


def rate(episodes: list[dict]) -> str:
    n, k = len(episodes), sum(e["success"] for e in episodes)
    low, high = wilson_interval(k, n)
    return f"{k}/{n} ({100 * low:.0f}-{100 * high:.0f}%)"


def paired(reference: list[dict], other: list[dict]) -> str:
    """Exact McNemar on the episodes both ran (same task, start and seed): b, c and p."""
    key = lambda e: (e["task_id"], e["init_state_task_id"], e["init_state"])  # noqa: E731
    outcome = {key(e): e["success"] for e in reference}
    pairs = [(outcome[key(e)], e["success"]) for e in other if key(e) in outcome]
    b = sum(r and not o for r, o in pairs)
    c = sum(o and not r for r, o in pairs)
    return f"{b}/{c}, p={mcnemar_exact(b, c):.2g}"


def run_label(row: dict) -> str:
    return f"{POLICIES[row['policy']][0]}, {row['training']['steps']} steps"


def instructed_plans(row: dict) -> str:
    """Episodes of own and swapped whose PLAN is the recording's PLAN of the instruction they were told."""
    episodes = row["conditions"]["own"] + row["conditions"]["swapped"]
    if "task_plans" not in row or all(e["plan"] is None for e in episodes):  # no PLAN: ACT, CoT off
        return ""
    return f"{sum(e['plan'] == row['task_plans'][str(e['task_id'])] for e in episodes)}/{len(episodes)}"


def draw_table(rows: list[dict]) -> str:
    rows = sorted(rows, key=lambda row: (list(POLICIES).index(row["policy"]), row["training"]["steps"], row["date"]))
    header = ["policy, training steps", "training min; evaluated from", *CONDITIONS, "PLAN of the instruction told"]
    lines = [
        "# The instruction decides: four policies from one libero_goal recording (2-core CPU)",
        "",
        "`benchmarks/language_benchmark.py` (its docstring says what each policy and condition is). libero_goal's",
        "bowl to the plate (8), the stove (1) and the top of the cabinet (4); trained on init states 0-3 (36 expert",
        "episodes), evaluated from the init states each row names (`first_episode` on: never in the recording), with",
        "LeRobot's step budget for the suite. Each cell: solved/episodes (Wilson 95% interval); the last column counts",
        "the episodes of own and swapped whose PLAN is the recording's PLAN of the instruction the episode was told.",
        "A row per run; `language_benchmark_cpu.json` holds every episode.",
        "",
        "| " + " | ".join(header) + " |",
        "|" + "---|" * len(header),
    ]
    for row in rows:
        cells = [rate(row["conditions"][c]) if c in row["conditions"] else not_run(row, c) for c in CONDITIONS]
        first, last = row["held_out_init_states"]
        load = row["training"].get("load_average_before")
        shared = " (shared)" if load is not None and load > SHARED_LOAD else ""
        training = f"{row['training']['minutes']}{shared}; init states {first}-{last}"
        lines.append(f"| {run_label(row)} | {training} | " + " | ".join([*cells, instructed_plans(row)]) + " |")
    for policy in ("cotinyvla", "cot_off", "paraphrases_off"):
        paper = [paper_cell(policy, c) for c in CONDITIONS]
        lines.append(f"| paper, {POLICIES[policy][0]} (%) | | " + " | ".join([*paper, ""]) + " |")
    lines += [
        "",
        "Paired tests (exact McNemar; b/c: episodes the reference solved and the other failed / the reverse), each",
        "intervention against the same run's `own`, on the same episodes:",
        "",
        "| run | " + " | ".join(CONDITIONS[2:]) + " |",
        "|---|" + "---|" * len(CONDITIONS[2:]),
    ]
    for row in rows:
        conditions = row["conditions"]
        if cells := [paired(conditions["own"], conditions[c]) if c in conditions else "" for c in CONDITIONS[2:]]:
            lines.append(f"| {run_label(row)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Where a contradictory PLAN took the bowl: the place the last THINK of each `given_plan` episode names:",
        "",
    ]
    for row in rows:
        if episodes := [e for e in row["conditions"].get("given_plan", []) if e.get("last_think")]:
            plan_place = sum(PLACE[NEXT_TASK[e["task_id"]]] in e["last_think"] for e in episodes)
            own_place = sum(PLACE[e["task_id"]] in e["last_think"] for e in episodes)
            lines.append(
                f"- {run_label(row)}: the given PLAN's place in {plan_place}/{len(episodes)}, the instruction's in "
                f"{own_place}/{len(episodes)} (solved {sum(e['success'] for e in episodes)})"
            )
    references = [row for row in rows if row["policy"] == "cotinyvla"]
    if references:
        reference = references[-1]
        lines += [
            "",
            f"Each run against {run_label(reference)} on the same condition and episodes (b: CoTinyVLA solved, the",
            "other failed; c: the reverse):",
            "",
            "| run | " + " | ".join(CONDITIONS) + " |",
            "|---|" + "---|" * len(CONDITIONS),
        ]
        for row in rows:
            if row is reference:
                continue
            ours, theirs = reference["conditions"], row["conditions"]
            cells = [paired(ours[c], theirs[c]) if c in theirs and c in ours else "" for c in CONDITIONS]
            lines.append(f"| {run_label(row)} | " + " | ".join(cells) + " |")
    lines += ["", "Runs (command, commit, machine):", ""]
    for row in rows:
        machine = row["machine"]
        lines.append(
            f"- {run_label(row)}: `{row['command']}` at {row['commit']}, {row['date']}; {row.get('cpu', 'cpu')}, "
            f"{machine.get('cpu_capability', '')}, oneDNN bf16 {machine.get('onednn_bf16')}, load average "
            f"{row['training'].get('load_average_before', 'unrecorded')} before training; "
            f"torch {machine['torch']}, transformers {machine['transformers']}, lerobot {row['lerobot']}"
        )
    lines += ["", "Episodes (task@task of the init state:init state, + solved, - not), per condition:", ""]
    for row in rows:
        for condition, episodes in row["conditions"].items():
            marks = ", ".join(
                f"{e['task_id']}@{e['init_state_task_id']}:{e['init_state']}{'+' if e['success'] else '-'}"
                for e in episodes
            )
            lines.append(f"- {run_label(row)}, {condition}: {marks}")
    return "\n".join(lines) + "\n"


def not_run(row: dict, condition: str) -> str:
    if row["policy"] == "act":
        return "n/a: reads no words" if condition in NEEDS_WORDS else "n/a: no PLAN"
    return "n/a: no PLAN" if condition in NEEDS_A_PLAN else "not run"


def paper_cell(policy: str, condition: str) -> str:
    value = PAPER.get(policy, {}).get(condition)
    return f"{value[0]} ({value[1]})" if value else ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out", type=Path, nargs="?")
    parser.add_argument("--policy", choices=POLICIES)
    parser.add_argument("--steps", type=int, help=f"training steps (default: {DEFAULT_STEPS})")
    parser.add_argument("--held-out", type=int, default=HELD_OUT_INIT_STATES, help="held-out init states per task")
    parser.add_argument("--eval-max-steps", type=int, help="step cap (default: LeRobot's for libero_goal)")
    parser.add_argument("--results", type=Path, default=Path(__file__).resolve().parent / "results")
    parser.add_argument("--table", action="store_true", help="redraw the table from the results file and stop")
    args = parser.parse_args()
    results = args.results / f"{RESULTS_NAME}.json"
    if not args.table:
        if args.out is None or args.policy is None:
            parser.error("OUT and --policy are needed unless --table")
        row = run_policy(args)
        args.results.mkdir(parents=True, exist_ok=True)
        # Read after the run: runs of other policies may have appended their rows meanwhile.
        rows = [*(json.loads(results.read_text()) if results.exists() else []), row]
        replace_atomically(results, (json.dumps(rows, indent=1) + "\n").encode())
    rows = json.loads(results.read_text()) if results.exists() else []
    (args.results / f"{RESULTS_NAME}.md").write_text(draw_table(rows))
    print(draw_table(rows))


def run_policy(args: argparse.Namespace) -> dict:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    # The commit the run starts from: later commits during an hour-long run must not claim its results.
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    train = args.out / args.policy / "train"
    if train.exists():
        raise SystemExit(f"error: {train} exists from an earlier run; remove it or choose another OUT")
    recording = (SUITE, TASKS, TRAINED_INIT_STATES, RECORDED_STEPS, NOISY_REPEATS, IMAGE_SIZE)
    backbone, dataset = prepare_quickstart_data(args.out / "recording", *recording, expert=EXPERT)
    steps = args.steps or DEFAULT_STEPS[args.policy]
    extra = POLICIES[args.policy][1]
    if extra is None:
        command = act_command(dataset, train, [steps])
    else:
        command = [*train_command(backbone, dataset, train, steps, BATCH_SIZE, IMAGE_SIZE), *extra]
    train.parent.mkdir(parents=True, exist_ok=True)
    load_before = os.getloadavg()[0]  # SHARED_LOAD reads it
    started = time.time()
    run_training(command, args.out / args.policy / "train.log")
    minutes = round((time.time() - started) / 60, 1)
    checkpoint = train / "checkpoints" / "last" / "pretrained_model"
    plans = task_plans(dataset)
    conditions = {}
    for condition in conditions_for(checkpoint):
        out = args.out / args.policy / f"eval_{condition}"
        conditions[condition] = evaluate(checkpoint, out, condition, plans, args.eval_max_steps, args.held_out)
        print(condition, rate(conditions[condition]), flush=True)
    return {
        "policy": args.policy,
        "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "commit": commit,
        "command": " ".join(["python", "benchmarks/language_benchmark.py", "OUT", *sys.argv[2:]]),
        "machine": environment(),
        "cpu": cpu_model(),
        "lerobot": lerobot.__version__,
        "training": {"steps": steps, "minutes": minutes, "batch_size": BATCH_SIZE, "load_average_before": load_before},
        "held_out_init_states": [TRAINED_INIT_STATES, TRAINED_INIT_STATES + args.held_out - 1],
        "conditions": conditions,
        "task_plans": {str(task): plan for task, plan in plans.items()},
    }


def cpu_model() -> str:
    """The CPU's model name and core count (environment() names the kernels, not the chip)."""
    cpuinfo = Path("/proc/cpuinfo")
    names = [
        line.split(":", 1)[1].strip() for line in cpuinfo.read_text().splitlines() if line.startswith("model name")
    ]
    return f"{names[0] if names else 'cpu'}, {os.cpu_count()} cores"


if __name__ == "__main__":
    main()
