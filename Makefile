# AgilePE: `make demo` and `make test` work on a fresh machine with python3 and make.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Test processes (pytest-xdist); each holds its own JAX (a few GB at most), so not one per core
# on a big machine by default; TEST_WORKERS=0 runs the suite in one process.
TEST_WORKERS ?= 2

.PHONY: demo test test-slow browser lint format bench bench-learn bench-league lock clean

$(STAMP): pyproject.toml requirements.lock
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "AgilePE needs Python >= 3.11 (found " + sys.version.split()[0] + ")")'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps -e .
	@touch $(STAMP)

demo: $(STAMP)  ## the main job on its built-in default
	$(VENV)/bin/agilepe demo

test: $(STAMP) browser  ## the test suite, without the slow learning runs
	$(PY) -m pytest -m "not slow" -q -n $(TEST_WORKERS) --dist loadfile

# Headless Chromium for tests/test_replay_html.py, from the Debian packages. Nothing to do when
# one is installed; without apt-get (or root) it says so and the browser test skips: never fails.
browser:
	@command -v chromium >/dev/null 2>&1 || command -v chromium-browser >/dev/null 2>&1 || \
	{ command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ] && \
	  echo "browser: installing chromium (apt-get)" && \
	  DEBIAN_FRONTEND=noninteractive apt-get update -qq >/dev/null && \
	  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium fonts-liberation >/dev/null; } || \
	echo "browser: no Chromium (apt-get install -y chromium); the headless-browser test will skip"

test-slow: $(STAMP)  ## only the slow learning runs
	$(PY) -m pytest -m slow -q

lint: $(STAMP)
	$(VENV)/bin/ruff check src tests benchmarks
	$(VENV)/bin/ruff format --check src tests benchmarks

format: $(STAMP)
	$(VENV)/bin/ruff format src tests benchmarks
	$(VENV)/bin/ruff check --fix src tests benchmarks

bench: $(STAMP)  ## benchmarks (print tables; see benchmarks/)
	$(PY) benchmarks/sim_throughput.py
	$(PY) benchmarks/env_throughput.py
	$(PY) benchmarks/train_throughput.py
	$(PY) benchmarks/scripted_league.py

bench-learn: $(STAMP)  ## learning from scratch against scripted opponents, 15 min per task
	$(PY) benchmarks/learn_vs_scripted.py

bench-league: $(STAMP)  ## SP, FSP and PFSP leagues on the quick preset, same frame budget
	$(PY) benchmarks/league_cpu.py
	$(PY) benchmarks/generalization.py runs/league_cpu/sp runs/league_cpu/fsp runs/league_cpu/pfsp

lock: $(STAMP)  ## re-pin requirements.lock from the current environment
	$(PY) -m pip freeze --exclude-editable | grep -v '^agilepe' > requirements.lock.new && mv requirements.lock.new requirements.lock

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis
