#!/usr/bin/env bash
# Distributed-rollout measurements: the same 60 iterations of go1-walk-workers in one
# process and as three processes over a router; go1-walk's own-worlds learner at the same
# budget; one worker of 128 worlds against two.
set -euo pipefail
B=target/exp1/dmcm
O=out/workers
N=60
mk() { # name source-topology [extra sed]
  sed -e "s/^iterations = .*/iterations = $N/" -e "s/^metrics_every = .*/metrics_every = 10/" \
      -e "/^snapshot_every/d" -e "/^state_path/d" -e "s#out/walk-workers/#$O/$1/#; s#out/walk/#$O/$1/#" \
      -e "s/^run = .*/run = \"$1\"/" "$2" > $O/$1.toml
  mkdir -p $O/$1
}
mk one-process data/topologies/cluster/go1-walk-workers.toml
mk routed data/topologies/cluster/go1-walk-workers.toml
mk own-worlds data/topologies/policies/go1-walk.toml
# One worker of 128 worlds (per_update 1), the learner as before.
mk one-worker data/topologies/cluster/go1-walk-workers.toml
python3 - <<'P'
p='out/workers/one-worker.toml'
s=open(p).read()
s=s.replace('inputs = ["w0.rollout", "w1.rollout"]','inputs = ["w0.rollout"]').replace('per_update = 2','per_update = 1')
s=s[:s.index('[[actor]]\nname = "w1"')]
open(p,'w').write(s)
P
/usr/bin/time -v $B run $O/one-process.toml --json > $O/one-process/run.json 2> $O/one-process/time.txt
/usr/bin/time -v $B run $O/own-worlds.toml --json > $O/own-worlds/run.json 2> $O/own-worlds/time.txt
/usr/bin/time -v $B run $O/one-worker.toml --json > $O/one-worker/run.json 2> $O/one-worker/time.txt
$B router --listen tcp/127.0.0.1:7461 > $O/routed/router.log 2>&1 &
R=$!
sleep 2
C="--mode client --connect tcp/127.0.0.1:7461"
$B actor w0 --topology $O/routed.toml $C --json > $O/routed/w0.json 2> $O/routed/w0.err &
$B actor w1 --topology $O/routed.toml $C --json > $O/routed/w1.json 2> $O/routed/w1.err &
/usr/bin/time -v $B actor learner --topology $O/routed.toml $C --json > $O/routed/run.json 2> $O/routed/time.txt
wait %2 %3 || true
kill $R
echo done
