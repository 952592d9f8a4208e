#!/usr/bin/env bash
# Seed 1 continued from its state at 1000 to 2000 iterations, with walking checks.
set -uo pipefail
B=target/exp1/dmcm
D=out/sweep/seed-1
$B run $D/walk-resume.toml --json > $D/run-resume.json 2> $D/run-resume.err
for N in 1250 1500 1750 2000; do
  $B go1 policy-eval --policy $D/walk-$N.ckpt --suite walk --trials 200 --csv $D/walk-check-$N.csv > $D/walk-check-$N.txt 2>> $D/eval.err
done
echo done > $D/resume.done
