# The two commands of the README. Both set the machine up first (scripts/setup.sh is
# idempotent and returns at once when nothing changed).
VENV ?= .venv
export MIXLINE_VENV := $(VENV)
export PYOPENGL_PLATFORM ?= osmesa

.PHONY: setup run test lint

setup:
	@scripts/setup.sh

run: setup
	@$(VENV)/bin/mixline cell --trials 3

test: setup
	@$(VENV)/bin/python -m ruff check .
	@$(VENV)/bin/python -m pytest -q

lint: setup
	@$(VENV)/bin/python -m ruff check .
	@$(VENV)/bin/python -m ruff format --check .
