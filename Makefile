# The two commands of the README: `make run` and `make test`. Each sets up what it needs.
PYTHON ?= python3
VENV   ?= .venv
PIP    := $(VENV)/bin/pip
STAMP  := $(VENV)/.install-stamp
DATA   ?= data

.PHONY: setup run label-demo test test-fast benchmark clean

setup: $(STAMP)
	@scripts/system-deps.sh

# Reinstall only when the project's requirements change.
$(STAMP): pyproject.toml constraints.txt
	@test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -c constraints.txt -e '.[all,dev]'
	@touch $@

# The service on the embedded default: API on 127.0.0.1:8000, a worker, SQLite and ./data.
run: setup
	SURGVIL_DATA_DIR=$(DATA) $(VENV)/bin/surgvil-label serve

# The same pipeline without the service, on one demo clip.
label-demo: setup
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
	$(VENV)/bin/python benchmarks/segmentation.py --episodes 8
	$(VENV)/bin/python benchmarks/pose_accuracy.py --masks predicted
	$(VENV)/bin/python benchmarks/shaft_axis.py
	$(VENV)/bin/python benchmarks/needle_accuracy.py
	$(VENV)/bin/python benchmarks/service.py

clean:
	rm -rf $(VENV) $(DATA)
