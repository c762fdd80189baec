#!/usr/bin/env bash
# The cross-domain benchmark of masking: one command that regenerates results/BENCHMARK.md.
#
#   experiments/benchmark.sh            # from the repository root (or anywhere: it cd's there)
#
# It runs `iamx report` over every domain's results folder that holds a run: the four μRTS maps
# with their reruns and sb3-maskable-ppo rows (sb3-4x4 to sb3-24x24), Taxi, Connect Four, the bench-*
# grids (Leduc hold'em, JobShop, Knapsack, chess) and the value-based ones (bench-*-dqn,
# connect-four-dqn, dqn-*), with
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
candidates=(
  results/paper-4x4 results/paper-4x4-rerun results/sb3-4x4
  results/paper-10x10 results/paper-10x10-rerun results/sb3-10x10
  results/paper-16x16 results/sb3-16x16 results/paper-24x24 results/sb3-24x24
  results/taxi results/connect-four
  results/bench-leduc results/bench-jobshop results/bench-knapsack results/bench-chess
)
# dqn-4x4-full is not a domain's grid but dqn-4x4's twin with another mask (mask_mode full): its
# runs carry dqn-4x4's variant names and seeds, so one table would pool the two masks as one.
for dir in results/bench-*-dqn results/connect-four-dqn results/dqn-*; do
  [[ -d $dir && $dir != results/dqn-4x4-full ]] && candidates+=("$dir")
done

folders=()
left=()
for dir in "${candidates[@]}"; do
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
lines.insert(2, "Regenerate with `experiments/benchmark.sh`, which ran the command below.\n")
path.write_text("\n".join(lines), encoding="utf-8")
PY
echo "benchmark: wrote $OUT (figures in $PLOTS/)"
