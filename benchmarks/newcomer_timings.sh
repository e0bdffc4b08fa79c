#!/usr/bin/env bash
# The timings a newcomer relies on, measured as a newcomer meets them: this repository's HEAD cloned into a
# fresh folder beside it (so `../shared/libero-assets` resolves as in a checkout), then the README's commands
# there, each timed in wall minutes: `.ci/setup`, `.venv/bin/cotinyvla quickstart`, `.venv/bin/python -m pytest`.
# A part's output goes to CLONE.PART.log beside the clone. The clone stays for later parts (`--clone DIR`); with its
# venv it takes about 8 GB, so remove it when done. Each part run appends a row (date, commit, part, exact
# command, minutes, exit status, machine, versions, load average before it) to
# benchmarks/results/newcomer_timings_cpu.json and redraws newcomer_timings_cpu.md from it; earlier rows stay.
#
#   bash benchmarks/newcomer_timings.sh                          # all three parts in a new clone
#   bash benchmarks/newcomer_timings.sh --setup --quickstart     # some parts; the path of the clone is printed
#   bash benchmarks/newcomer_timings.sh --clone DIR --tests      # later parts in that clone
#   bash benchmarks/newcomer_timings.sh --dry-run                # the plumbing: clones, prints each command,
#                                                                # runs `true` for it, writes to a temporary folder
#
# Options: --setup, --quickstart, --tests (the parts; none named: all three, in that order), --clone DIR (run in
# DIR, cloning HEAD there unless it is a clone already), --results DIR (default benchmarks/results; with
# --dry-run a new temporary folder), --dry-run.
set -euo pipefail
repository="$(cd "$(dirname "$0")/.." && pwd)"
parts=() clone="" results="" dry_run=false
while [ $# -gt 0 ]; do
  case "$1" in
    --setup | --quickstart | --tests) parts+=("${1#--}") ;;
    --clone) clone="${2:?--clone needs a folder}"; shift ;;
    --results) results="${2:?--results needs a folder}"; shift ;;
    --dry-run) dry_run=true ;;
    -h | --help) sed -n '2,/^set -euo/p' "$0" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) echo "error: unknown argument $1 (expected --setup, --quickstart, --tests, --clone DIR, --results DIR or --dry-run)" >&2; exit 2 ;;
  esac
  shift
done
[ ${#parts[@]} -gt 0 ] || parts=(setup quickstart tests)
if [ -z "$results" ]; then
  if $dry_run; then results="$(mktemp -d)"; else results="$repository/benchmarks/results"; fi
fi
mkdir -p "$results"
results="$(cd "$results" && pwd)"

if [ -z "$clone" ]; then
  clone="$(mktemp -d "$(dirname "$repository")/newcomer_timings.XXXXXX")"
fi
if [ ! -d "$clone/.git" ]; then
  git clone --quiet "$repository" "$clone"
  git -C "$clone" checkout --quiet "$(git -C "$repository" rev-parse HEAD)"
fi
clone="$(cd "$clone" && pwd)"
echo "clone: $clone ($(git -C "$clone" rev-parse --short HEAD))"

declare -A commands=(
  [setup]=".ci/setup"
  [quickstart]=".venv/bin/cotinyvla quickstart"
  [tests]=".venv/bin/python -m pytest"
)

python_here() {  # the clone's venv once set-up made it, else this repository's, else the system's
  for python in "$clone/.venv/bin/python" "$repository/.venv/bin/python" python3; do
    command -v "$python" >/dev/null 2>&1 && { echo "$python"; return; }
  done
}

record() {  # part, command, minutes, exit status, load average before
  local python
  python="$(python_here)"
  "$python" - "$results" "$@" "$(git -C "$clone" rev-parse --short HEAD)" "$clone" "$python" \
    "$( (lscpu 2>/dev/null || true) | sed -n 's/^Model name: *//p' | head -1)" "$(nproc)" "$dry_run" <<'PYTHON'
import datetime
import json
import sys
from pathlib import Path

results, part, command, minutes, status, load, commit, clone, python, cpu, cores, dry_run = sys.argv[1:]
try:
    import importlib.metadata
    import importlib.util

    import torch

    bf16 = torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported()
    onednn_bf16 = "yes" if bf16 else "no"  # a property of the CPU and torch's build: any venv's torch can say
    versions = f"torch {torch.__version__}"
    versions += f", lerobot {importlib.metadata.version('lerobot')}" if importlib.util.find_spec("lerobot") else ""
except ImportError:  # no torch on this machine yet
    versions, onednn_bf16 = "", "unknown"
if Path(python) != Path(clone) / ".venv" / "bin" / "python":
    versions = "no venv in the clone yet"
row = {
    "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
    "commit": commit, "part": part, "command": f"cd {clone} && {command}", "minutes": float(minutes),
    "exit_status": int(status), "dry_run": dry_run == "true",
    "machine": {"cpu": cpu, "cores": int(cores), "onednn_bf16": onednn_bf16, "load_average_before": float(load)},
    "versions": versions,
}
json_path, md_path = Path(results) / "newcomer_timings_cpu.json", Path(results) / "newcomer_timings_cpu.md"
data = json.loads(json_path.read_text()) if json_path.exists() else {"runs": []}
data["runs"].append(row)
json_path.write_text(json.dumps(data, indent=2) + "\n")
lines = [
    "# Newcomer timings: set-up, the quickstart and the default tests from a fresh clone",
    "",
    "`bash benchmarks/newcomer_timings.sh` clones HEAD into a fresh folder beside the repository and times each part",
    "there (wall minutes); a row per part run, the newest last. The machine's CPU, cores, oneDNN bf16 kernels (from",
    "torch) and its 1-minute load average before the part; every field: `newcomer_timings_cpu.json`.",
    "",
    "| date | commit | part | command | minutes | exit | CPU | cores | oneDNN bf16 | load before | versions |",
    "|---|---|---|---|---|---|---|---|---|---|---|",
]
for r in data["runs"]:
    machine, command = r["machine"], r["command"].split(" && ", 1)[-1]
    lines.append(
        f"| {r['date']} | {r['commit']} | {r['part']}{' (dry run)' if r['dry_run'] else ''} | `{command}` "
        f"| {r['minutes']} | {r['exit_status']} | {machine['cpu']} | {machine['cores']} | {machine['onednn_bf16']} "
        f"| {machine['load_average_before']} | {r['versions']} |"
    )
md_path.write_text("\n".join(lines) + "\n")
PYTHON
}

failed=0
for part in setup quickstart tests; do
  [[ " ${parts[*]} " == *" $part "* ]] || continue
  command="${commands[$part]}"
  load="$(cut -d' ' -f1 /proc/loadavg)"
  echo "[$part] $command"
  start="$(date +%s.%N)"
  status=0
  if $dry_run; then
    (cd "$clone" && true) || status=$?
  else
    (cd "$clone" && $command) 2>&1 | tee "$clone.$part.log" || status=$?
  fi
  minutes="$(awk -v start="$start" -v end="$(date +%s.%N)" 'BEGIN { printf "%.1f", (end - start) / 60 }')"
  record "$part" "$command" "$minutes" "$status" "$load"
  echo "[$part] exit $status, $minutes min"
  [ "$status" -eq 0 ] || failed=1
  if [ "$part" = setup ] && [ "$status" -ne 0 ]; then
    echo "error: .ci/setup failed; the other parts need its venv" >&2
    break
  fi
done
echo "results: $results/newcomer_timings_cpu.md"
exit "$failed"
