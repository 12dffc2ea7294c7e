# posetrellis: the README's quick start is `make demo` and `make test`.
# Both create .venv if missing and install the project into it (and, as root, the Debian packages it needs).
# `make test` runs the tests against the PostgreSQL and Redis configured for them (POSETRELLIS_TEST_PG_*,
# POSETRELLIS_TEST_REDIS_URL; the machine's on 5432 and 6379 by default) or, where those do not answer,
# against throwaway ones that tests/helpers/with_servers.py starts (installing the servers as root) and removes.

PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
APT_STAMP := $(VENV)/.apt-installed
TEST_APT_STAMP := $(VENV)/.apt-test-installed
# libusb for open3d, Mesa's EGL and llvmpipe for pyrender's offscreen rendering
APT_PACKAGES := libusb-1.0-0 libegl1 libegl-mesa0 libgl1-mesa-dri libgles2 libglvnd0
# for the tests only (not in the Docker image): chromium for the dashboard's browser tests (Playwright drives it)
TEST_APT_PACKAGES := chromium

.PHONY: install demo test lint unit bench clean apt

install: $(STAMP)

# install the Debian packages named in $(1) that are missing (as root; otherwise print the line to run)
define apt_install
	@missing=""; for p in $(1); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -z "$$missing" ]; then :; \
	elif [ "$$(id -u)" = "0" ]; then \
		echo "installing Debian packages:$$missing"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $$missing; \
	else \
		echo "missing Debian packages; run: sudo apt-get install -y$$missing"; \
	fi
	@mkdir -p $(VENV) && touch $@
endef

$(APT_STAMP): Makefile
	$(call apt_install,$(APT_PACKAGES))

$(TEST_APT_STAMP): Makefile
	$(call apt_install,$(TEST_APT_PACKAGES))

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): pyproject.toml $(BIN)/python $(APT_STAMP)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	@touch $@

DEMO_DIR ?= out/demo

# synthesise a 2 s scene (no empty-scene frames: the background model starts from an estimate
# made from the sequence), build the tiny exemplar library, run the s-det-pred job (List Viterbi
# with predictions) on the embedded default (SQLite database and broker, a local worker pool) and
# print its result; then the rendering benchmark
demo: install
	rm -rf $(DEMO_DIR)
	$(BIN)/posetrellis synth --preset smoke --out $(DEMO_DIR) --seed 0
	$(BIN)/posetrellis library build --preset tiny --out $(DEMO_DIR)/tiny.ptlib
	POSETRELLIS_HOME=$(abspath $(DEMO_DIR))/home $(BIN)/posetrellis run $(DEMO_DIR)/smoke_000 --config s-det-pred \
		--library $(DEMO_DIR)/tiny.ptlib --out $(DEMO_DIR)/result.json
	$(BIN)/posetrellis bench render --seconds 1

lint: install
	$(BIN)/ruff check services workers api tests migrations
	$(BIN)/ruff format --check services workers api tests migrations
	$(BIN)/mypy

unit: install $(TEST_APT_STAMP)
	$(BIN)/python -m tests.helpers.with_servers -- $(BIN)/pytest -q

test: lint unit

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
