# monodr: every install step lives here, so a green CI means a new user succeeds too.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.monodr-installed
# Root installs apt packages directly; other users go through sudo.
SUDO := $(shell [ "$$(id -u)" = "0" ] || echo sudo)
APT_PACKAGES := libosmesa6 libgl1 libglu1-mesa
OUT ?= outputs

.PHONY: setup system-deps demo test bench clean

setup: $(STAMP)

system-deps:
	@need="$(APT_PACKAGES)"; \
	ldconfig -p | grep -q libOSMesa && need=""; \
	$(PYTHON) -c "import venv, ensurepip" 2>/dev/null || need="$$need python3-venv"; \
	if [ -z "$$need" ]; then \
	  echo "[setup] system packages already present"; \
	else \
	  echo "[setup] installing $$need"; \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$need; \
	fi

# torch goes first and pinned: a looser spec would pull a multi-GB CUDA build here.
# PyOpenGL goes last with --no-deps: pyrender pins 3.1.0, whose OSMesa binding is broken,
# and any step that re-resolves pyrender would quietly put 3.1.0 back.
$(STAMP): pyproject.toml
	$(MAKE) system-deps
	[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[test]'
	$(PY) -m pip install -q --no-deps PyOpenGL==3.1.10
	$(PY) -c "import torch, pyrender, OpenGL; print('[setup] torch', torch.__version__, '| PyOpenGL', OpenGL.__version__)"
	touch $(STAMP)

demo: setup
	PYOPENGL_PLATFORM=osmesa $(PY) benchmarks/bench_render.py --quick --out $(OUT)/demo
	PYOPENGL_PLATFORM=osmesa $(VENV)/bin/make-cars --out $(OUT)/demo/cars --count 16 --seed 0
	PYOPENGL_PLATFORM=osmesa $(VENV)/bin/synth-kitti --out $(OUT)/demo/synth --frames 4 --seed 0 --cars $(OUT)/demo/cars
	$(PY) benchmarks/synth_preview.py $(OUT)/demo/synth $(OUT)/demo/synth_preview.png
	@echo; echo "demo outputs:"; echo "  $(OUT)/demo/renders.png  (renderer vs pyrender)"; \
	  echo "  $(OUT)/demo/results.json  (renderer timings)"; \
	  echo "  $(OUT)/demo/cars/contact_sheet.png  (procedural cars)"; \
	  echo "  $(OUT)/demo/synth/training/  (synthetic KITTI frames)"; \
	  echo "  $(OUT)/demo/synth_preview.png  (frames with their labels and depth)"

test: setup
	PYOPENGL_PLATFORM=osmesa $(PY) -m pytest -q -n 2 tests

bench: setup
	PYOPENGL_PLATFORM=osmesa $(PY) benchmarks/bench_render.py --out $(OUT)/bench
	$(PY) benchmarks/bench_eval.py

clean:
	rm -rf $(VENV) $(OUT) *.egg-info
