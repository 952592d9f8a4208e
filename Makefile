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

# The main job, until the Go1 meta-learner pool and the policy actors exist: collectors
# roll out the Go1 over a small task grid (a dataset in MCAP), the meta-learner actor
# trains DMCM on sine tasks in one process (metrics and checkpoints recorded to MCAP),
# then a quick zero-shot recombination experiment writes tables and plots.
run: setup
	@mkdir -p $(OUT)/sine
	$(CARGO) run --release -- collect data/topologies/go1-collect.toml --out $(OUT)/go1-dataset.mcap | tee $(OUT)/go1-dataset.txt
	$(CARGO) run --release -- terrain preview 27 --out $(OUT)/terrain-stairs.png
	$(CARGO) run --release -- run data/topologies/sine-meta.toml --record $(OUT)/sine-meta.mcap --json > $(OUT)/report.json
	$(CARGO) run --release -- inspect $(OUT)/sine-meta.mcap | tee $(OUT)/recording.txt
	$(CARGO) run --release -- sine zero-shot --quick --out $(OUT)/sine | tee $(OUT)/sine/zero-shot.txt
	@echo "Go1 dataset: $(OUT)/go1-dataset.mcap ($(OUT)/go1-dataset.txt), report: $(OUT)/report.json, recording: $(OUT)/sine-meta.mcap, tables and plots: $(OUT)/sine/"

bench: setup
	$(CARGO) run --release -- bench bus
	$(CARGO) run --release -- bench sim

clean-deps:
	rm -rf .deps
