# jaxsoft: two commands do all the set-up (see README).
#   make run    install into .venv and run the main job on the shipped defaults
#   make test   install into .venv and run the whole test suite on CPU
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: install run test bench lock clean

install: $(STAMP)

$(STAMP): requirements.lock pyproject.toml
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "jaxsoft needs Python 3.11+ (set PYTHON=...)"'
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.lock
	$(PY) -m pip install --quiet --no-deps -e .
	@touch $(STAMP)

# The main job: thesis experiment 1 (Kaa + Baxter base placement) on the shipped
# defaults; builds the two workspace tables into the cache on first use.
run: install
	$(VENV)/bin/jaxsoft place configs/exp1_kaa_baxter.toml --out runs/exp1

test: install
	JAX_PLATFORMS=cpu $(PY) -m pytest -q -n 2 --dist loadfile --durations=15

bench: install
	JAX_PLATFORMS=cpu $(PY) benchmarks/run_all.py

lock:
	$(PY) -m pip freeze --all --exclude-editable | grep -v -e '^jaxsoft' -e '^pip==' > requirements.lock.new
	(echo '# Pinned dependencies of jaxsoft (pip freeze --all of a working environment, Python 3.11, CPU;'; \
	 echo '# setuptools too: the wheel test builds without isolation, and a new venv has setuptools 65).'; \
	 echo '# Regenerate: make lock'; cat requirements.lock.new) > requirements.lock && rm requirements.lock.new

clean:
	rm -rf $(VENV) build *.egg-info
