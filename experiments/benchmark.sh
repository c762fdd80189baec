#!/usr/bin/env bash
# The cross-domain benchmark of masking: its grids, the runs they train, and its page.
#
#   experiments/benchmark.sh                 # regenerate results/BENCHMARK.md from what is in results/
#   experiments/benchmark.sh --runs [ARGS]   # train every grid's missing runs (iamx sweep ARGS),
#                                            # grid after grid; run it again after any crash
#   experiments/benchmark.sh --list          # the grid files, one a line, in the page's order
#
# From the repository root (or anywhere: it cd's there). The benchmark is the grids listed
# below, each trained into results/<grid name> (iamx sweep's default): the four μRTS maps with
# their reruns and sb3-maskable-ppo rows (sb3-4x4 to sb3-24x24), Taxi, Connect Four, the bench-*
# grids (Leduc hold'em, JobShop, Knapsack, chess) and the value-based ones (bench-*-dqn,
# connect-four-dqn, dqn-*). --runs hands ARGS to every `iamx sweep` (--jobs 2, --dry-run to see
# each grid's state); a clone's committed runs are done on disk, so it trains only what is
# missing, and a grid whose sweep fails does not stop the next (the exit status says so).
#
# The page runs `iamx report` over every grid's folder that holds a run, with
#   --normalize threshold   an IQM over domains, each return divided by its solve threshold
#   --finished-only         a run still training is left out and listed as pending, so a grid
#                           that is partly done shows its finished seeds only
#   --plots results/benchmark   the figures, mr_retention.png among them
#   --notes results/BENCHMARK-notes.md   the reading of the tables, by hand
# A folder that is missing, or holds no run yet, is left out and named in the notes file's
# generated paragraph (between its two markers), so the page says which domains are pending.
# A census per environment (iamx envs, 4096 steps) is part of the run: minutes in all.
set -euo pipefail
cd "$(dirname "$0")/.."

IAMX=${IAMX:-.venv/bin/iamx}
OUT=results/BENCHMARK.md
PLOTS=results/benchmark
NOTES=results/BENCHMARK-notes.md

# In the report's order: the study's domain first, then the others, then value-based grids.
grids=(
  paper-4x4 paper-4x4-rerun sb3-4x4
  paper-10x10 paper-10x10-rerun sb3-10x10
  paper-16x16 sb3-16x16 paper-24x24 sb3-24x24
  taxi connect-four
  bench-leduc bench-jobshop bench-knapsack bench-chess
)
# dqn-4x4-full is not a domain's grid but dqn-4x4's twin with another mask (mask_mode full): its
# runs carry dqn-4x4's variant names and seeds, so one table would pool the two masks as one.
for file in experiments/bench-*-dqn.toml experiments/connect-four-dqn.toml experiments/dqn-*.toml; do
  name=$(basename "$file" .toml)
  [[ $name != dqn-4x4-full ]] && grids+=("$name")
done

case "${1:-}" in
  --list)
    printf 'experiments/%s.toml\n' "${grids[@]}"
    exit 0
    ;;
  --runs)
    shift
    for arg in "$@"; do
      if [[ $arg == --out || $arg == --out=* || $arg == --results* ]]; then
        echo "benchmark.sh --runs: $arg: each grid trains into its own results/<grid name>; valid: any other iamx sweep argument" >&2
        exit 2
      fi
    done
    failed=()
    for name in "${grids[@]}"; do
      echo "benchmark: iamx sweep experiments/$name.toml $*" >&2
      "$IAMX" sweep "experiments/$name.toml" "$@" || failed+=("$name")
    done
    if ((${#failed[@]})); then
      echo "benchmark: these grids' sweeps did not finish: ${failed[*]}" >&2
      exit 1
    fi
    exit 0
    ;;
  "") ;;
  *)
    echo "benchmark.sh: unknown argument '$1'; valid: --runs [iamx sweep args], --list, or none" >&2
    exit 2
    ;;
esac

folders=()
left=()
for name in "${grids[@]}"; do
  dir=results/$name
  if [[ ! -d $dir ]]; then
    left+=("\`${dir#results/}\` (no folder yet)")
  elif ! compgen -G "$dir/*/run.mcap" >/dev/null; then
    left+=("\`${dir#results/}\` (no run started yet)")
  else
    folders+=("$dir")
  fi
done
if ((${#left[@]})); then
  echo "benchmark: left out (nothing to report yet): ${left[*]}" >&2
fi

# The notes' generated paragraph: which folders this report leaves out (none: says so).
begin='<!-- begin: written by experiments/benchmark.sh -->'
end='<!-- end: written by experiments/benchmark.sh -->'
if ((${#left[@]})); then
  joined=$(printf '%s, ' "${left[@]}")
  paragraph="Folders not in this report yet: ${joined%, }."
else
  paragraph="Every domain's folder is in this report."
fi
python3 - "$NOTES" "$begin" "$end" "$paragraph" <<'PY'
import sys
from pathlib import Path

path, begin, end, paragraph = Path(sys.argv[1]), *sys.argv[2:]
text = path.read_text(encoding="utf-8")
head, rest = text.split(begin, 1)
_, tail = rest.split(end, 1)
path.write_text(f"{head}{begin}\n{paragraph}\n{end}{tail}", encoding="utf-8")
PY

"$IAMX" report "${folders[@]}" --normalize threshold --finished-only \
  --out "$OUT" --plots "$PLOTS" --notes "$NOTES"

# The one command that makes the page, above the `iamx report` line it ran.
python3 - "$OUT" <<'PY'
import sys
from pathlib import Path

path = Path(sys.argv[1])
lines = path.read_text(encoding="utf-8").split("\n")
lines[0] = "# The cross-domain benchmark of masking"
lines.insert(
    2,
    "Regenerate with `experiments/benchmark.sh`, which ran the command below; train the runs it\n"
    "lacks with `experiments/benchmark.sh --runs` (docs/domains.md).\n",
)
path.write_text("\n".join(lines), encoding="utf-8")
PY
echo "benchmark: wrote $OUT (figures in $PLOTS/)"
