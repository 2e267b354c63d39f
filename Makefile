# Two commands do all the set-up on a fresh machine:
#   make train   -> creates .venv on first use, then runs the default CPU curriculum
#   make test    -> creates .venv on first use, then runs the test suite
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: venv train test evaluate benchmark report reproduce clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e ".[dev]"
	touch $(STAMP)

venv: $(STAMP)

train: $(STAMP)
	$(PY) -m terranav_jax.train $(ARGS)

test: $(STAMP)
	$(PY) -m pytest -q $(ARGS)

benchmark: $(STAMP)
	$(PY) -m terranav_jax.benchmark $(ARGS)

evaluate: $(STAMP)
	$(PY) -m terranav_jax.evaluate $(ARGS)

report: $(STAMP)
	$(PY) -m terranav_jax.report $(ARGS)

# Every row of Tables IV, VI and VII over seeds (configs/reproduce.yaml; resumable)
reproduce: $(STAMP)
	$(PY) -m terranav_jax.report.reproduce $(ARGS)

clean:
	rm -rf $(VENV) .cache runs
