# Two commands on a fresh clone: `make run` (the embedded default federation) and `make test`.
# Both create .venv on first use. torch is pinned first: an open range would pull a multi-GB CUDA build.
# --no-compile: byte-compiling every installed module up front doubled the install time here; Python
# compiles what is imported, when it is imported.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed-stamp
TORCH ?= torch==2.13.0
ARGS ?=
# Tests spread over two pytest workers; a module whose tests share a fixture or a resource marks itself
# pytest.mark.xdist_group and stays on one.
TEST_WORKERS ?= 2

.PHONY: run test test-fast lint bench d3rlpy compose-smoke docker-lock

$(STAMP): pyproject.toml fedora_tools/d3rlpy-requirements.txt fedora_tools/citylearn-requirements.txt
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --no-compile "$(TORCH)"
	$(VENV)/bin/pip install --quiet --no-compile -e ".[test]"
	$(VENV)/bin/pip install --quiet --no-compile --no-deps -r fedora_tools/d3rlpy-requirements.txt
	$(VENV)/bin/pip install --quiet --no-compile --no-deps -r fedora_tools/citylearn-requirements.txt
	touch $(STAMP)

# CQL and IQL (algorithm=cql|iql) through d3rlpy, without its gymnasium pin; make test installs it too.
d3rlpy: $(STAMP)

run: $(STAMP)
	$(VENV)/bin/fedora run $(ARGS)

bench: $(STAMP)
	$(VENV)/bin/fedora bench $(ARGS)

# The linter and the type checker run first: a finding fails before the suite has run for minutes.
# pytest exits 5 when it collects nothing: that is a failure here too.
test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy common
	$(VENV)/bin/python -m pytest -n $(TEST_WORKERS) --dist loadgroup $(ARGS); status=$$?; \
	if [ $$status -eq 5 ]; then echo "no tests were collected" >&2; exit 1; fi; exit $$status

# The subset for iteration: everything but the tests marked slow (real federations, Docker, a fresh venv).
test-fast: $(STAMP)
	$(VENV)/bin/python -m pytest -n $(TEST_WORKERS) --dist loadgroup -m "not slow" $(ARGS)

# Lint, formatting and types (settings in pyproject.toml), without the tests.
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy common

# The image built and the compose federation run on a private Docker engine (root; see docker/compose-smoke.sh).
compose-smoke: $(STAMP)
	PYTHON=$(VENV)/bin/python bash docker/compose-smoke.sh

# docker/requirements.lock from .venv, after changing the dependencies or docker/.env.
docker-lock: $(STAMP)
	PYTHON=$(VENV)/bin/python bash docker/lock-requirements.sh
