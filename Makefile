# The two commands of the README: `make demo` (the main job) and `make test`.
# Each sets up whatever is missing first (OS libraries, .venv, dependencies).
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TEST_STAMP := $(VENV)/.installed-test

.PHONY: demo test lint format setup setup-test check-lock lock

# A changed lock (constraints.txt) or pyproject reinstalls .venv from the lock.
$(STAMP): pyproject.toml constraints.txt scripts/setup.sh
	./scripts/setup.sh
	touch $(STAMP)

$(TEST_STAMP): $(STAMP)
	./scripts/setup.sh --test
	touch $(TEST_STAMP)

setup: $(STAMP)

setup-test: $(TEST_STAMP)

demo: $(STAMP)
	$(BIN)/coopsar demo --headless

# Lint, format, the layers (import-linter contracts in pyproject.toml), dead code (vulture,
# its allowlist in vulture_allowlist.py), then the tests.
test: $(TEST_STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/lint-imports
	$(BIN)/vulture
	$(BIN)/python -m pytest -n 2 --dist loadgroup

# The installed versions are exactly the locked ones (CI runs this on its fresh install).
check-lock: $(TEST_STAMP)
	$(BIN)/python -m pip check
	$(BIN)/python scripts/check_lock.py constraints.txt

# Re-resolve constraints.txt to the newest versions pyproject.toml allows. Commit the new
# file only after `make test` passes on it (the stamp makes that run reinstall from it).
lock:
	./scripts/lock.sh

lint: $(STAMP)
	$(BIN)/ruff check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .
