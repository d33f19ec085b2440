# The two commands of the README: `make run` and `make test`. Each sets up what it needs.
PYTHON ?= python3
VENV   ?= .venv
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.install-stamp
DATA   ?= data

.PHONY: setup run test test-fast benchmark clean

setup: $(STAMP)
	@scripts/system-deps.sh

# Reinstall only when the project's requirements change.
$(STAMP): pyproject.toml constraints.txt
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -c constraints.txt -e '.[all,dev]'
	@touch $@

run: setup
	$(VENV)/bin/surgvil-label demo --out $(DATA)/demo
	$(VENV)/bin/surgvil-label label $(DATA)/demo/video.mp4 --instrument lnd --camera $(DATA)/demo/camera.json \
		--task "pick up the needle" --out $(DATA)/demo-episode --overwrite

test: setup
	@scripts/system-deps.sh --test
	$(VENV)/bin/python -m pytest

test-fast: setup
	$(VENV)/bin/python -m pytest -m "not slow"

benchmark: setup
	$(VENV)/bin/python benchmarks/synth_speed.py
	$(VENV)/bin/python benchmarks/render_speed.py --fitting-only
	$(VENV)/bin/python benchmarks/pose_accuracy.py
	$(VENV)/bin/python benchmarks/segmentation.py --poses
	$(VENV)/bin/python benchmarks/needle_accuracy.py

clean:
	rm -rf $(VENV) $(DATA)/demo $(DATA)/demo-episode
