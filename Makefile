# The two commands: `make run` (the main job) and `make test` (the whole suite).
# Each first installs what is missing into the checkout (scripts/setup-deps.sh).
CARGO ?= cargo
OUT ?= out

.PHONY: setup build test run bench clean-deps

setup:
	@scripts/setup-deps.sh

build: setup
	$(CARGO) build --release

test: setup
	$(CARGO) test --workspace

# The main job (topologies write under out/): collectors roll out the Go1 over a small
# task grid and an evaluation grid (datasets in MCAP); the meta-learner actor trains the
# DMCM dynamics model on the first, the context extractor adapts terrain and robot
# contexts on the second, two PPO learners train briefly with and without those contexts,
# `dmcm go1 eval` reads the model, `dmcm go1 policy-eval` runs the paper's policy
# evaluation briefly (50 trials per condition) on the vanilla policy and the naive trot;
# then DMCM on sine tasks (metrics and checkpoints recorded to MCAP) and a quick zero-shot
# recombination experiment write tables and plots.
run: setup
	@mkdir -p $(OUT)/sine
	$(CARGO) run --release -- collect data/topologies/go1-collect.toml --out $(OUT)/go1-dataset.mcap | tee $(OUT)/go1-dataset.txt
	$(CARGO) run --release -- collect data/topologies/go1-collect-eval.toml --out $(OUT)/go1-eval.mcap | tee $(OUT)/go1-eval.txt
	$(CARGO) run --release -- terrain preview 27 --out $(OUT)/terrain-stairs.png
	$(CARGO) run --release -- run data/topologies/go1-meta.toml --record $(OUT)/go1-meta.mcap --json > $(OUT)/go1-meta.json
	$(CARGO) run --release -- go1 eval --checkpoint $(OUT)/go1-meta.ckpt --dataset $(OUT)/go1-eval.mcap | tee $(OUT)/go1-model.txt
	$(CARGO) run --release -- go1 policy-eval --policy $(OUT)/go1-vanilla-best.ckpt --trials 50 --csv $(OUT)/go1-policy-eval-vanilla.csv | tee $(OUT)/go1-policy-eval.txt
	$(CARGO) run --release -- go1 policy-eval --policy trot --trials 50 --csv $(OUT)/go1-policy-eval-trot.csv --trajectories $(OUT)/go1-watch.mcap | tee -a $(OUT)/go1-policy-eval.txt
	$(CARGO) run --release -- run data/topologies/sine-meta.toml --record $(OUT)/sine-meta.mcap --json > $(OUT)/report.json
	$(CARGO) run --release -- inspect $(OUT)/sine-meta.mcap | tee $(OUT)/recording.txt
	$(CARGO) run --release -- sine zero-shot --quick --out $(OUT)/sine | tee $(OUT)/sine/zero-shot.txt
	@echo "Go1 datasets: $(OUT)/go1-dataset.mcap, $(OUT)/go1-eval.mcap; Go1 model: $(OUT)/go1-meta.json, $(OUT)/go1-model.txt, contexts $(OUT)/go1-contexts.csv, policies $(OUT)/go1-policy.ckpt $(OUT)/go1-vanilla.ckpt, their evaluation $(OUT)/go1-policy-eval.txt, trials to watch in Foxglove $(OUT)/go1-watch.mcap; sine report: $(OUT)/report.json, recording: $(OUT)/sine-meta.mcap, tables and plots: $(OUT)/sine/"

bench: setup
	$(CARGO) run --release -- bench bus
	$(CARGO) run --release -- bench sim

clean-deps:
	rm -rf .deps
