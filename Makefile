# Set-up and entry points. On a fresh machine with only Python:
#   make demo   # creates .venv, installs the pinned CPU torch first, then the package; runs the demo
#   make test   # same set-up, then the default (fast) test suite
#   make docs   # same set-up, then the documentation site (with the API reference) into site/
#   make lint   # same set-up, then ruff's lint and format checks (pyproject.toml's [tool.ruff])
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
TORCH  := torch==2.13.0
STAMP  := $(VENV)/.installed
# pytest-xdist workers for `make test` (most tests are single-threaded training runs; `TEST_WORKERS=1` runs them in
# one process)
TEST_WORKERS ?= 2

.PHONY: install demo test test-slow docs lint clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# torch first and pinned: a bare `torch` requirement would pull a multi-GB CUDA build
	$(PY) -m pip install --quiet $(TORCH)
	$(PY) -m pip install --quiet -e '.[mujoco,test,docs,launchers,loggers]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) recipes/demo.py

# --durations: the slowest tests are listed at the end, to keep the default run short (under ~10 minutes)
test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --durations=15

test-slow: $(STAMP)   # the long tests; Ray's (row blocks on Ray actors) need the ray extra, installed here
	$(PY) -m pip install --quiet -e '.[ray]'
	$(PY) -m pytest -q -m slow

lint: $(STAMP)   # what the pre-commit hooks check, on the whole tree
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

docs: $(STAMP)   # the site (docs/ and the API reference from the docstrings) into site/; warnings fail
	$(VENV)/bin/mkdocs build --strict --quiet

clean:
	rm -rf $(VENV) runs multirun outputs demo_output site
