#!/usr/bin/env bash
# One stage of `make run`: says its name, runs it, says its time, and appends a row to
# OUT/stages.tsv (name, output file, the paper's figure, seconds) that `dmcm report
# --stages` turns into the report's first table.
#   scripts/stage.sh OUT NAME OUTPUT-FILE PAPER-FIGURE 'COMMAND'
set -uo pipefail
if [ $# -ne 5 ]; then
  echo "usage: $0 OUT NAME OUTPUT-FILE PAPER-FIGURE 'COMMAND'" >&2
  exit 2
fi
out=$1 name=$2 file=$3 paper=$4 cmd=$5
mkdir -p "$out"
echo "==> $name" >&2
start=$(date +%s.%N)
bash -o pipefail -c "$cmd"
rc=$?
secs=$(awk -v a="$start" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
if [ $rc -ne 0 ]; then
  echo "<== $name: FAILED after $secs s (exit $rc)" >&2
  exit $rc
fi
printf '%s\t%s\t%s\t%s\n' "$name" "$file" "$paper" "$secs" >> "$out/stages.tsv"
echo "<== $name: $secs s" >&2
