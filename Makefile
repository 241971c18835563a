# formation_mj: set-up, demo, tests, benchmarks.
#   make demo        create .venv if missing, install, run the transport demo (runs/demo/)
#   make test        same set-up, run the whole test suite
#   make test-quick  the suite without the physics-heavy tests (-m "not slow")
#   make bench       run every benchmarks/*.py
#   make docs        the documentation site: docs/gen/*.py write the generated pages, then
#                    `mkdocs build --strict` into site/ (a broken link or reference fails)
#   make lint        ruff over the whole tree, then mypy over the package (both configured in
#                    pyproject.toml); CI runs it first
#   make latest      a second venv (.venv-latest) with the newest releases: what moved, then the quick tests

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
RAY_STAMP := $(VENV)/.installed-ray
DOCS_STAMP := $(VENV)/.installed-docs
BENCHMARL_STAMP := $(VENV)/.installed-benchmarl
WARP_STAMP := $(VENV)/.installed-warp
# torch comes first and pinned (a CPU build; a local wheel folder is used when the machine has
# one) so that stable-baselines3 never pulls a CUDA build of several GB.
TORCH := torch==2.13.0
TORCH_LINKS := $(if $(wildcard /opt/wheels/torch-*),--find-links /opt/wheels,)
GL := MUJOCO_GL=egl
# the suite runs on this many pytest-xdist workers (each test still runs alone in its worker)
PYTEST_WORKERS ?= 2

.PHONY: .venv demo test test-quick lint bench docs latest clean

.venv: $(STAMP)

# constraints.txt pins every package (the versions the README's figures were made with)
$(STAMP): pyproject.toml constraints.txt
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --upgrade pip
	$(VPY) -m pip install $(TORCH_LINKS) $(TORCH)
	$(VPY) -m pip install -c constraints.txt -e '.[dev,rl]'
	touch $(STAMP)

# The extras on top of the base install (torch is already pinned by it, so pip keeps the CPU
# build), each behind its own stamp; the test targets add them all, `make demo` none:
#   ray        Ray (0.25 GB), for `--ray` and its tests
#   benchmarl  BenchMARL with TorchRL and TensorDict (formation_mj.benchmarl and its tests)
#   docs       MkDocs, Material, mkdocstrings and Playwright (the site's browser test); `make docs`
#   warp       MuJoCo Warp (0.4 GB: mujoco-warp, warp-lang with its CPU compiler), so that the
#              Warp tests run on Warp's CPU device rather than skip (docs/scaling.md)
$(VENV)/.installed-%: $(STAMP)
	$(VPY) -m pip install -c constraints.txt -e '.[$*]'
	touch $@

demo: .venv
	$(GL) $(VENV)/bin/formation-mj demo --overwrite --compare

test: $(RAY_STAMP) $(DOCS_STAMP) $(BENCHMARL_STAMP) $(WARP_STAMP)
	$(GL) $(VPY) -m pytest -q -n $(PYTEST_WORKERS)

test-quick: $(RAY_STAMP) $(DOCS_STAMP) $(BENCHMARL_STAMP) $(WARP_STAMP)
	$(GL) $(VPY) -m pytest -q -n $(PYTEST_WORKERS) -m "not slow"

lint: .venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/mypy

# docs/gen/*.py write docs/generated/ (env cards with their videos, paper, robot, CLI and
# scenario pages; FORMATION_MJ_DOCS_FORCE=1 re-renders the cached videos and pictures)
docs: $(DOCS_STAMP)
	$(GL) $(VPY) docs/gen/build.py
	$(VENV)/bin/mkdocs build --strict

bench: .venv
	@set -e; for f in benchmarks/*.py; do \
		echo "== $$f"; $(GL) $(VPY) $$f; \
	done

latest:
	test -x .venv-latest/bin/python || $(PYTHON) -m venv .venv-latest
	.venv-latest/bin/python -m pip install --upgrade pip
	.venv-latest/bin/python -m pip install $(TORCH_LINKS) $(TORCH)
	.venv-latest/bin/python -m pip install --upgrade -e '.[dev,rl,ray,benchmarl]'
	.venv-latest/bin/python -m pip freeze --exclude-editable | sed 's/+cpu$$//' | sort > .venv-latest/freeze.txt
	@echo "== moved from constraints.txt:"; grep -v '^#' constraints.txt | sort | comm -13 - .venv-latest/freeze.txt || true
	$(GL) .venv-latest/bin/python -m pytest -q -n $(PYTEST_WORKERS) -m "not slow"

clean:
	rm -rf runs build site docs/generated *.egg-info .pytest_cache
