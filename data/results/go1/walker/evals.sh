#!/usr/bin/env bash
# Readings of the two walker-data models (issue 11); run from the repository root.
set -uo pipefail
B=target/exp2/dmcm-eval
R=data/results/go1/walker
$B go1 eval --checkpoint out/go1-walker.ckpt --dataset out/go1-walker-eval.mcap --json > $R/eval-dmcm-1500.json &
$B go1 eval --checkpoint out/go1-walker.ckpt --dataset out/go1-walker-ood.mcap --json > $R/eval-ood-dmcm-1500.json
wait
for g in eval ood eval-192 ood-192; do
  $B go1 compare --a out/go1-walker.ckpt --b out/go1-walker-cavia.ckpt --dataset out/go1-walker-$g.mcap --tasks 200 > $R/compare-$g.txt
done
$B go1 matrix --checkpoint out/go1-walker.ckpt --dataset out/go1-walker-matrix.mcap --out $R/matrix > $R/matrix.txt
$B go1 curves --csv $R/curve-dmcm-1500.csv --csv $R/curve-cavia-1500.csv --out $R/curves-1500.png
echo done
