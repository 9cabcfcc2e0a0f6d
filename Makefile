# Two targets do all the set-up on a fresh machine (see README.md):
#   make demo   install into .venv, then run the main job
#   make test   install into .venv, then run the tests
# Both install the same thing (the package with the $(EXTRAS) extra, once: the stamp file), so the
# second of them does not install again.
# torch goes in first and pinned: a bare `torch` requirement would pull a multi-GB CUDA build.
PYTHON ?= python3
VENV   ?= .venv
TORCH  ?= torch==2.13.0
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.mbpg-installed
OUT    ?= runs/demo
EXTRAS ?= dev

.PHONY: demo test test-slow test-ray lint docs bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH)"
	$(BIN)/python -m pip install --quiet -e ".[$(EXTRAS)]"
	touch $(STAMP)

# The main job starts its run folder afresh (a run folder never mixes runs: mbpg refuses to write
# into one that holds another run's results).
demo: $(STAMP)
	rm -rf $(OUT)
	$(BIN)/mbpg demo --out $(OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -m "slow and not ray"

# The optional Ray runner: installs the ray extra, then its tests (a two-node loopback cluster too).
test-ray: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[ray]"
	$(BIN)/python -m pytest -q -m ray

# The API reference and guide (docs/, mkdocs.yml) into site/; --strict: a warning (a broken link, a
# docstring whose Args do not match its signature) fails the build. The docs extra is installed once
# (its own stamp, redone when pyproject.toml changes).
DOCS_STAMP := $(VENV)/.mbpg-docs-installed

$(DOCS_STAMP): $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[docs]"
	touch $(DOCS_STAMP)

docs: $(DOCS_STAMP)
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict --site-dir site

lint: $(STAMP)
	$(BIN)/ruff check mbpg planners imitation pipelines tests demos bench

clean:
	rm -rf $(VENV) runs site .pytest_cache
