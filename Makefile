# granconv workbench. `make setup` then `make run`; `make test` is what CI runs.
VENV    ?= .venv
PY      := $(VENV)/bin/python
PIP     := $(VENV)/bin/pip
SUDO    := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
PYTEST  := $(PY) -m pytest
RUNDIR  ?= runs/default

.PHONY: setup run test bench validate report campaign clean

setup: $(VENV)/.installed
	@command -v liggghts >/dev/null 2>&1 || { \
	  echo "installing LIGGGHTS (Debian package liggghts)"; \
	  $(SUDO) apt-get update -qq && \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq liggghts openmpi-bin >/dev/null; }
	@command -v chromium >/dev/null 2>&1 || { \
	  echo "installing chromium (report screenshots)"; \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null || \
	  { $(SUDO) apt-get update -qq && $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }; }
	@liggghts -h >/dev/null 2>&1 </dev/null; command -v liggghts
	@$(PY) -m compileall -q -j 2 granconv coarse_grain continuum compare dem_cases tests studies >/dev/null  # .pyc once, here: with PYTHONDONTWRITEBYTECODE set, every process would recompile ~45 modules (0.1 s)
	@$(PY) -m granconv.warmup | tail -1   # numba kernels compiled into their disk caches once, here
	@$(PY) -c "import granconv; print('granconv', granconv.__version__, 'ready')"

$(VENV)/.installed: pyproject.toml
	@[ -x $(PY) ] || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -e '.[test]'
	@touch $@

run:
	$(VENV)/bin/granconv sweep compare/examples/default.toml --out $(RUNDIR)
	@echo "--- verdicts (parameters, grid, convergence, flags): $(RUNDIR)/report/summary.txt"
	@cat $(RUNDIR)/report/summary.txt

# two workers (pytest-xdist): most tests wait on subprocesses (LIGGGHTS, stage CLIs); measured on this
# 2-core machine, the default suite takes about half the serial wall time. --dist loadgroup keeps the
# tests that read the one shared tiny DEM run (tests/conftest.py) on one worker: the run is made once
test:
	$(PYTEST) -m "not slow and not bench" -q -n 2 --dist loadgroup

validate:
	$(PYTEST) -m "slow" -q

bench:
	$(PYTEST) -m "bench" -q -s

report:
	$(VENV)/bin/granconv report $(RUNDIR)

# The campaign (docs/results/README.md): aspect ratio and onset sweeps, resumable — rerun the same
# command after an interruption; up-to-date stages are skipped. Summaries go to docs/results/.
CAMPAIGN ?= runs/campaign
campaign:
	@status=0; \
	$(VENV)/bin/granconv sweep studies/campaign/aspect.toml --out $(CAMPAIGN)/aspect || status=$$?; \
	$(VENV)/bin/granconv sweep studies/campaign/onset.toml --out $(CAMPAIGN)/onset || status=$$?; \
	$(VENV)/bin/granconv sweep studies/cg_crosscheck/sweep.toml --out $(CAMPAIGN)/cg_crosscheck || status=$$?; \
	$(PY) studies/cg_crosscheck/crosscheck.py $(CAMPAIGN)/cg_crosscheck --out docs/results/cg_crosscheck || status=$$?; \
	$(VENV)/bin/granconv campaign $(CAMPAIGN)/aspect $(CAMPAIGN)/onset --out docs/results/campaign || status=$$?; \
	exit $$status

clean:
	rm -rf build *.egg-info .pytest_cache
