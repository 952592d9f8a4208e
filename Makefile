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
# then DMCM on sine tasks (metrics and checkpoints recorded to MCAP), a quick zero-shot
# recombination experiment, and a walking policy (10 minutes of PPO) with its walking
# check. Each stage says its name and its time (scripts/stage.sh); it ends by printing one
# report, out/REPORT.md: a table of every stage with its headline figure, then their outputs.
run: setup
	@mkdir -p $(OUT)/sine
	@rm -f $(OUT)/stages.tsv
	@$(CARGO) build --release
	@scripts/stage.sh $(OUT) "Go1 collection (training grid)" $(OUT)/go1-dataset.txt "-" '$(CARGO) run --release --quiet -- collect data/topologies/quickstart/go1-collect.toml --out $(OUT)/go1-dataset.mcap | tee $(OUT)/go1-dataset.txt'
	@scripts/stage.sh $(OUT) "Go1 collection (evaluation grid)" $(OUT)/go1-eval.txt "-" '$(CARGO) run --release --quiet -- collect data/topologies/quickstart/go1-collect-eval.toml --out $(OUT)/go1-eval.mcap | tee $(OUT)/go1-eval.txt'
	@scripts/stage.sh $(OUT) "Terrain preview" $(OUT)/terrain-stairs.png "-" '$(CARGO) run --release --quiet -- terrain preview 27 --out $(OUT)/terrain-stairs.png'
	@scripts/stage.sh $(OUT) "Go1 dynamics model, contexts, two short policies" $(OUT)/go1-meta.json "-" '$(CARGO) run --release --quiet -- run data/topologies/quickstart/go1-meta.toml --record $(OUT)/go1-meta.mcap --json > $(OUT)/go1-meta.json'
	@scripts/stage.sh $(OUT) "Go1 dynamics model: recombined against random contexts" $(OUT)/go1-model.txt "recombined below random (a figure)" '$(CARGO) run --release --quiet -- go1 eval --checkpoint $(OUT)/go1-meta.ckpt --dataset $(OUT)/go1-eval.mcap | tee $(OUT)/go1-model.txt'
	@scripts/stage.sh $(OUT) "Paper's policy evaluation (50 trials)" $(OUT)/go1-policy-eval.txt "-" '$(CARGO) run --release --quiet -- go1 policy-eval --policy $(OUT)/go1-vanilla-best.ckpt --trials 50 --csv $(OUT)/go1-policy-eval-vanilla.csv | tee $(OUT)/go1-policy-eval.txt && $(CARGO) run --release --quiet -- go1 policy-eval --policy trot --trials 50 --csv $(OUT)/go1-policy-eval-trot.csv --trajectories $(OUT)/go1-watch.mcap | tee -a $(OUT)/go1-policy-eval.txt'
	@scripts/stage.sh $(OUT) "Sine DMCM meta-training (600 steps)" $(OUT)/report.json "0.0225 at 6000 steps" '$(CARGO) run --release --quiet -- run data/topologies/quickstart/sine-meta.toml --record $(OUT)/sine-meta.mcap --json > $(OUT)/report.json'
	@scripts/stage.sh $(OUT) "Sine recording's channels" $(OUT)/recording.txt "-" '$(CARGO) run --release --quiet -- inspect $(OUT)/sine-meta.mcap | tee $(OUT)/recording.txt'
	@scripts/stage.sh $(OUT) "Sine zero-shot recombination (quick)" $(OUT)/sine/zero-shot.txt "0.0893 ± 0.0090" '$(CARGO) run --release --quiet -- sine zero-shot --quick --out $(OUT)/sine | tee $(OUT)/sine/zero-shot.txt'
	@scripts/stage.sh $(OUT) "Walking policy (600 PPO iterations)" $(OUT)/go1-walk.json "-" '$(CARGO) run --release --quiet -- run data/topologies/quickstart/go1-walk-quick.toml --json > $(OUT)/go1-walk.json'
	@scripts/stage.sh $(OUT) "Walking check (50 trials)" $(OUT)/go1-walk-eval.txt "-" '$(CARGO) run --release --quiet -- go1 policy-eval --policy $(OUT)/go1-walk.ckpt --suite walk --trials 50 --csv $(OUT)/go1-walk-eval.csv --trajectories $(OUT)/go1-walk-watch.mcap > $(OUT)/go1-walk-eval.txt'
	@scripts/stage.sh $(OUT) "Walking policy's curves" $(OUT)/go1-walk-return.png "-" '$(CARGO) run --release --quiet -- go1 ppo-curves --csv $(OUT)/go1-walk-curve.csv --out $(OUT)/go1-walk.png > /dev/null'
	@$(CARGO) run --release --quiet -- report --title "make run" --out $(OUT)/REPORT.md --stages $(OUT)/stages.tsv \
		"Go1 collection (training grid)=$(OUT)/go1-dataset.txt" \
		"Go1 collection (evaluation grid)=$(OUT)/go1-eval.txt" \
		"Go1 dynamics model: self-adapted, recombined and random contexts=$(OUT)/go1-model.txt" \
		"Paper's policy evaluation (50 trials): the 150-iteration vanilla policy and the naive trot=$(OUT)/go1-policy-eval.txt" \
		"Walking policy (600 PPO iterations): the walking check, 50 trials=$(OUT)/go1-walk-eval.txt" \
		"Walking policy: episode return along training=$(OUT)/go1-walk-return.png" \
		"Walking policy: episode length along training=$(OUT)/go1-walk-length.png" \
		"Walking policy: velocity error along training=$(OUT)/go1-walk-rmse.png" \
		"Sine: zero-shot recombination=$(OUT)/sine/zero-shot.txt" \
		"Stair climbing: where the stair policy, its training legs and its table are=data/results/go1/climb/README.md"
	@echo "(trials to watch in Foxglove: $(OUT)/go1-watch.mcap, $(OUT)/go1-walk-watch.mcap; recordings: $(OUT)/go1-meta.mcap, $(OUT)/sine-meta.mcap)"

bench: setup
	$(CARGO) run --release -- bench bus
	$(CARGO) run --release -- bench sim

clean-deps:
	rm -rf .deps
