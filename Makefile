# All targets create .venv when it is missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Every distribution of the workspace: common, one per service, and the tools at the root.
SERVICES := $(sort $(dir $(wildcard services/*/pyproject.toml)))
DISTS := common/ $(SERVICES)
PYPROJECTS := pyproject.toml $(addsuffix pyproject.toml,$(DISTS))
SOURCES := common/amber $(addsuffix amber,$(SERVICES)) amber

.PHONY: demo test lint typecheck contracts unit integration up bench clean

$(STAMP): $(PYPROJECTS)
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet --config-settings editable_mode=compat $(addprefix -e ./,$(DISTS:/=)) -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/amber demo --world worlds/default_room.toml --walls all

up: $(STAMP)
	$(BIN)/amber up --world worlds/default_room.toml

lint: $(STAMP)
	$(BIN)/ruff check $(SOURCES) tests
	$(BIN)/ruff format --check $(SOURCES) tests

typecheck: $(STAMP)
	$(BIN)/mypy $(SOURCES)

contracts: $(STAMP)
	$(BIN)/lint-imports

unit: $(STAMP)
	$(BIN)/pytest -q tests/unit

integration: $(STAMP)
	$(BIN)/pytest -q tests/integration

test: lint typecheck contracts $(STAMP)
	$(BIN)/pytest -q

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
