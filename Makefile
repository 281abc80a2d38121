# One virtual env at .venv with everything (lerobot included). Both targets create or update it.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Python 3.12 per .python-version: a pyenv shim or system python3.12; pyenv installs it if missing.
PYTHON ?= $(shell command -v python3.12 2>/dev/null || (command -v pyenv >/dev/null && pyenv install -s 3.12 >&2 && pyenv prefix 3.12 | sed 's|$$|/bin/python3.12|') || echo python3)

.PHONY: venv test demo bench lint clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[all]"
	@touch $(STAMP)

# one torch thread: on small shared machines (2 cores) torch's default threading makes the suite
# 10x slower and erratic; the tests check correctness, benchmarks measure speed
test: $(STAMP)
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} $(PY) -m pytest

demo: $(STAMP)
	$(PY) -m tlfsd_torch demo

bench: $(STAMP)
	$(PY) benchmarks/bench_core.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
