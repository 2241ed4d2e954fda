# Every target creates or refreshes the local virtualenv from the project's own files first.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OUT    ?= out

.PHONY: demo test bench lint clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	# MAVProxy for the interop test and for users; its declared extras (vtk, opencv, wx) are not needed headless.
	$(PY) -m pip install -q --no-deps 'MAVProxy>=1.8.70'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/gcs offline table3 --out $(OUT)/table3

test: $(STAMP)
	$(VENV)/bin/ruff check gcs vehicle_sim protocol tests
	$(VENV)/bin/mypy gcs vehicle_sim protocol
	$(PY) -m pytest -q

bench: $(STAMP)
	$(PY) -m tests.bench --out bench.json

lint: $(STAMP)
	$(VENV)/bin/ruff check gcs vehicle_sim protocol tests
	$(VENV)/bin/mypy gcs vehicle_sim protocol

clean:
	rm -rf $(VENV) $(OUT) bench.json .pytest_cache .mypy_cache .ruff_cache
