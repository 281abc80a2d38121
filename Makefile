# One virtual env at .venv with everything (lerobot included). Both targets create or update it.
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# Python 3.12 per .python-version: a pyenv shim or system python3.12; pyenv installs it if missing.
PYTHON ?= $(shell command -v python3.12 2>/dev/null || (command -v pyenv >/dev/null && pyenv install -s 3.12 >&2 && pyenv prefix 3.12 | sed 's|$$|/bin/python3.12|') || echo python3)

.PHONY: venv test demo lerobot-demo bench lint clean

venv: $(STAMP)

# the LeRobot plugins (plugins/, see docs/integrations.md) are installed with the rest, so that
# lerobot-eval finds --env.type=tlfsd_* and --policy.type=tlfsd
PLUGINS := plugins/lerobot_env_tlfsd plugins/lerobot_policy_tlfsd

$(STAMP): pyproject.toml $(addsuffix /pyproject.toml,$(PLUGINS))
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[all]" $(addprefix -e ,$(PLUGINS))
	@touch $(STAMP)

# one torch thread per test process: on small shared machines (2 cores) torch's default threading
# makes the suite 10x slower and erratic; the tests check correctness, benchmarks measure speed.
# The tests run in one process per core (pytest-xdist; TEST_WORKERS=0 runs them in this process).
TEST_WORKERS ?= auto
test: $(STAMP)
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} $(PY) -m pytest -n $(TEST_WORKERS) --dist worksteal

demo: $(STAMP)
	$(PY) -m tlfsd_torch demo

# TLFSD in LeRobot's own command line: fit a policy checkpoint on the shipped dataset, then lerobot-eval it
# (headless) in the env of the dataset's scene; lerobot prints pc_success
LEROBOT_DEMO := out/lerobot_demo
lerobot-demo: $(STAMP)
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} $(PY) -m tlfsd_torch fit --dataset data/reaching_2d_obstacle \
		--n-points 51 --policy-out $(LEROBOT_DEMO)/policy --no-progress
	rm -rf $(LEROBOT_DEMO)/eval
	OMP_NUM_THREADS=$${OMP_NUM_THREADS:-1} HF_HUB_OFFLINE=1 $(VENV)/bin/lerobot-eval \
		--policy.path=$(LEROBOT_DEMO)/policy --policy.device=cpu \
		--env.type=tlfsd_point_reach_2d --env.scene=data/reaching_2d_obstacle \
		--eval.n_episodes=20 --eval.batch_size=20 --eval.use_async_envs=false --eval.recording=true \
		--seed=0 --output_dir=$(LEROBOT_DEMO)/eval

bench: $(STAMP)
	$(PY) benchmarks/bench_core.py

lint: $(STAMP)
	$(VENV)/bin/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
