#!/usr/bin/env bash
# go1-walk-no-knees-height.toml with seed 1, and go1-walk-paper-obs.toml (the paper's
# observation and estimator, the same reward), each at 1000 iterations on one core
# (threads = 1, torch_threads = 1) beside the 700-point DMCM training; snapshots from
# 500 on through the walking check (200 trials per condition).
set -uo pipefail
B=target/runbin2/dmcm   # the binary of commit 4846f2f's PPO code
R=data/results/go1/walk/no-knees-height/sweep
one_core() { sed -e "s/^iterations = .*/iterations = 1000/" -e "s/^torch_threads = .*/torch_threads = 1/" -e "s/^threads = .*/threads = 1/" "$@"; }
S=1; D=out/walk-height-seed-$S; mkdir -p $D
one_core -e "s#out/walk-no-knees-height/#$D/#" -e "s/^run = .*/run = \"walk-height-seed-$S\"/" \
    -e "s/^\[actor.ppo_learner.env\]/[actor.ppo_learner.env]\nseed = $S/" \
    -e "s/^\[actor.ppo_learner.ppo\]/[actor.ppo_learner.ppo]\nseed = $S/" data/topologies/policies/go1-walk-no-knees-height.toml > $R/seed-$S.toml
D=out/walk-paper-obs-1000; mkdir -p $D
one_core -e "s#out/walk-paper-obs/#$D/#" -e "s/^run = .*/run = \"walk-paper-obs-1000\"/" data/topologies/policies/go1-walk-paper-obs.toml > $R/paper-obs.toml
for t in seed-1:out/walk-height-seed-1 paper-obs:out/walk-paper-obs-1000; do
  name=${t%%:*}; D=${t#*:}
  /usr/bin/time -v $B run $R/$name.toml --json > $R/$name-run.json 2> $R/$name-run.time.txt
  cp $D/walk-curve.csv $R/$name-curve.csv
  for N in 500 750 1000; do
    $B go1 policy-eval --policy $D/walk-$N.ckpt --suite walk --trials 200 --threads 1 --csv $R/$name-check-$N.csv > $R/$name-check-$N.txt 2>> $R/eval.err
  done
done
echo done > $R/.done
