#!/usr/bin/env bash
# Seed sweep of go1-walk.toml: 1000 iterations per seed, snapshots every 250, each
# snapshot from 500 on through the walking check (200 trials per condition).
set -uo pipefail
B=target/exp1/dmcm  # the release binary of commit 4610f06 (the PPO code of 68b2a2f)
O=out/sweep
for S in 1 2; do  # a third seed was cut for the session's time
  D=$O/seed-$S
  mkdir -p $D
  sed -e "s/^iterations = .*/iterations = 1000/" -e "s#out/walk/#$D/#" -e "s/^run = .*/run = \"walk-seed-$S\"/" \
      -e "s/^\[actor.ppo_learner.env\]/[actor.ppo_learner.env]\nseed = $S/" \
      -e "s/^\[actor.ppo_learner.ppo\]/[actor.ppo_learner.ppo]\nseed = $S/" data/topologies/policies/go1-walk.toml > $D/walk.toml
  $B run $D/walk.toml --json > $D/run.json 2> $D/run.err
  for N in 500 750 1000; do
    $B go1 policy-eval --policy $D/walk-$N.ckpt --suite walk --trials 200 --csv $D/walk-check-$N.csv > $D/walk-check-$N.txt 2>> $D/eval.err
  done
done
echo done
