# cotrans: `make demo` runs the main job, `make test` the whole suite; each installs first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: install test test-fast demo dc-motor bench faults fuzz soak clean

install: $(STAMP)

# Re-run pip only when the project's metadata changed; the editable install tracks the sources.
# -qq: errors only. A machine whose pip config lists index folders without some packages makes pip
# warn "Location … is ignored" once per package (a page on a fresh install); errors still show.
# --no-compile: Python compiles a module's bytecode when it is first imported, so only what runs is
# compiled (pip compiling every installed module took half of the install's CPU on a fresh machine).
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -qq --upgrade pip
	$(BIN)/python -m pip install -qq --no-compile -e '.[test]'
	touch $(STAMP)

# Two workers (pytest-xdist) for everything but the tests that run the cell as processes in real time
# (REAL_TIME); those run after, one after another with nothing beside them: beside another test on two
# cores a full stack's emulator fell behind (a wrench rate of 86 Hz for 100, a 117 ms gap past the
# bridge's watchdog). `make test WORKERS=0` runs the first part in this process too.
WORKERS ?= 2
PYTEST := $(BIN)/python -m pytest -q -n $(WORKERS) --dist loadgroup
REAL_TIME := stack or ros or netns

test: install
	$(PYTEST) --durations=20 -m "not ($(REAL_TIME))"; first=$$?; \
	$(BIN)/python -m pytest -q --durations=20 -m "$(REAL_TIME)"; second=$$?; \
	test $$first -eq 0 -a $$second -eq 0

# The part that needs nothing beyond the checkout and runs in about two minutes on two cores: every
# unit-level test; no part of the cell as processes or in real time, no ROS 1, no network namespaces,
# no whole scenario run, replay through the oracle or fuzzing (the markers are in pyproject.toml).
FAST := not stack and not ros and not netns and not cell and not slow
test-fast: install
	$(PYTEST) --durations=10 -m "$(FAST)"

# The main job: the paper's experiment 1 on the full stack (emulator, bridge, controller as processes).
demo: install
	$(BIN)/cotrans demo --out $(OUT)/demo --json $(OUT)/demo/results.json
	@echo "figures and the profile in $(OUT)/demo/, recording $(OUT)/demo/run.mcap (Foxglove), results $(OUT)/demo/results.json"

# The paper's §6 DC-motor study (figures + table).
dc-motor: install
	$(BIN)/cotrans paper dc-motor --out $(OUT)/dc-motor --json $(OUT)/dc-motor/metrics.json

# Every benchmark in benchmarks/, one process after another, each to $(OUT)/bench/<name>.json; then the
# issue's figures in benchmarks/results.json and the table in benchmarks/results.md. A subset:
# $(BIN)/python benchmarks/run_all.py --out $(OUT)/bench --only ft_ingest (the others' JSON is merged).
bench: install
	$(BIN)/python benchmarks/run_all.py --out $(OUT)/bench

# The whole fault matrix (59 cells of push_release on the full stack, ~10 min); the report is kept in docs/faults.md.
faults: install
	$(BIN)/cotrans faults --out $(OUT)/faults --json $(OUT)/faults/faults.json --md docs/faults.md

# Every decoder and parser under Hypothesis with 10^5 inputs each (the suite runs a few hundred).
fuzz: install
	HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest -q -p no:cacheprovider --hypothesis-show-statistics \
	  tests/fuzz/test_fuzz_decoders.py tests/fuzz/test_fuzz_ros_wire.py

# 10 minutes of guided motion with moderate faults: memory, sockets, threads and loop timing.
soak: install
	$(BIN)/cotrans soak --minutes 10 --out $(OUT)/soak --json $(OUT)/soak/soak.json

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .hypothesis *.egg-info
