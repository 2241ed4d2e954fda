# Every target creates or refreshes the local virtualenv from the project's own files first.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= out

# pipefail: a failing pip must fail the target even though its output goes through a filter.
SHELL       := /bin/bash
.SHELLFLAGS := -o pipefail -c
# pip without -q, cut to one line per package it fetches: a sign of life during the first install
# (about 90 s) without pages of "Requirement already satisfied".
PIP_LOG := { grep -E --line-buffered '^(Collecting|Successfully installed|ERROR)' || true; }

.PHONY: demo drills table3 test bench lint clean

# Editable install (a .pth file, see pyproject.toml): `.venv/bin/gcs` runs the working tree, so
# edits take effect without re-running make; the stamp only tracks pyproject.toml's dependencies.
$(STAMP): pyproject.toml
	@echo "[make] virtualenv $(VENV) (python: $(PYTHON))"
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@echo "[make] upgrading pip"
	$(PY) -m pip install -q --upgrade pip
	@echo "[make] installing frftc-sitl (editable) with its dependencies and test tools from pyproject.toml:"
	@echo "[make]   numpy scipy cvxpy clarabel pydantic pymavlink eclipse-zenoh matplotlib pytest hypothesis"
	@echo "[make]   mavsdk ruff mypy ... (about 90 s on a fresh machine; one line per package fetched)"
	$(PY) -m pip install --progress-bar off -e '.[test]' | $(PIP_LOG)
	@echo "[make] installing MAVProxy (no deps: it requires vtk, opencv and shapely, about 220 MB, for map"
	@echo "[make]   and 3D modules a headless run never loads; what it imports is in the test extra)"
	$(PY) -m pip install --progress-bar off --no-deps 'MAVProxy>=1.8.70' | $(PIP_LOG)
	touch $(STAMP)
	@echo "[make] $(VENV) is ready"

# The live drill: 5 vehicles + gcs serve + Zenoh, link loss (Fig. 13) and failure (Fig. 14); < 2 min.
demo: $(STAMP)
	$(VENV)/bin/gcs demo --out demo-out

# The drill matrix (issue 13): every drill of gcs/drills/default.toml in a fresh loopback formation;
# report.json, report.md and one figure per drill in drills-out/ (12-15 min; exit 1 if one failed).
drills: $(STAMP)
	$(VENV)/bin/gcs drills run --out drills-out

# The offline reproduction of Table 3 and Figs. 5-14.
table3: $(STAMP)
	$(VENV)/bin/gcs offline table3 --out $(OUT)/table3

# -n 2: pytest-xdist on two workers (the suite takes about half as long as serially); --dist
# loadgroup keeps the live set-up tests (tests/test_live_*.py, grouped in conftest.py) on one worker,
# so two of them never run at once; -rs lists any skip with its reason, and FRFTC_REQUIRE_INTEROP=1
# turns the interop skips (MAVProxy or MAVSDK missing) into failures naming the tool.
# PYTEST_ARGS narrows a run: make test PYTEST_ARGS='-k mavproxy'.
PYTEST_ARGS ?=
test: $(STAMP)
	$(VENV)/bin/ruff check gcs vehicle_sim protocol tests
	$(VENV)/bin/mypy gcs vehicle_sim protocol tests
	FRFTC_REQUIRE_INTEROP=1 $(PY) -m pytest -q -rs -n 2 --dist loadgroup $(PYTEST_ARGS)

bench: $(STAMP)
	$(PY) -m tests.bench --out bench.json

lint: $(STAMP)
	$(VENV)/bin/ruff check gcs vehicle_sim protocol tests
	$(VENV)/bin/mypy gcs vehicle_sim protocol tests

clean:
	rm -rf $(VENV) $(OUT) demo-out drills-out bench.json .pytest_cache .mypy_cache .ruff_cache
