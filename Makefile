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

# The main job, until the Go1 and learner actors exist: the sine pipeline in one
# process, recorded to MCAP, with its report and the recording's channel table.
run: setup
	@mkdir -p $(OUT)
	$(CARGO) run --release -- run data/topologies/sine.toml --record $(OUT)/sine.mcap --json > $(OUT)/report.json
	$(CARGO) run --release -- inspect $(OUT)/sine.mcap | tee $(OUT)/recording.txt
	@echo "report: $(OUT)/report.json, recording: $(OUT)/sine.mcap"

bench: setup
	$(CARGO) run --release -- bench bus

clean-deps:
	rm -rf .deps
