# formation_mj: set-up, demo, tests, benchmarks.
#   make demo        create .venv if missing, install, run the transport demo (runs/demo/)
#   make test        same set-up, run the whole test suite
#   make test-quick  the suite without the physics-heavy tests (-m "not slow")
#   make bench       run every benchmarks/*.py

PYTHON ?= python3
VENV := .venv
VPY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# torch comes first and pinned (a CPU build; a local wheel folder is used when the machine has
# one) so that stable-baselines3 never pulls a CUDA build of several GB.
TORCH := torch==2.13.0
TORCH_LINKS := $(if $(wildcard /opt/wheels/torch-*),--find-links /opt/wheels,)
GL := MUJOCO_GL=egl

.PHONY: .venv demo test test-quick bench clean

.venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(VPY) || $(PYTHON) -m venv $(VENV)
	$(VPY) -m pip install --upgrade pip
	$(VPY) -m pip install $(TORCH_LINKS) $(TORCH)
	$(VPY) -m pip install -e '.[dev,rl,ray]'
	touch $(STAMP)

demo: .venv
	$(GL) $(VENV)/bin/formation-mj demo --overwrite --compare

test: .venv
	$(GL) $(VPY) -m pytest -q

test-quick: .venv
	$(GL) $(VPY) -m pytest -q -m "not slow"

bench: .venv
	@set -e; for f in benchmarks/*.py; do \
		echo "== $$f"; $(GL) $(VPY) $$f; \
	done

clean:
	rm -rf runs build *.egg-info .pytest_cache
