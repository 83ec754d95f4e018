# monodr: every install step lives here, so a green CI means a new user succeeds too.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.monodr-installed
# Root installs apt packages directly; other users go through sudo.
SUDO := $(shell [ "$$(id -u)" = "0" ] || echo sudo)
APT_PACKAGES := libosmesa6 libgl1 libglu1-mesa
# A headless browser: the tests load fit-kitti's report.html in it (tests/fit/report/test_page.py).
BROWSER_PACKAGE := chromium-headless-shell
OUT ?= outputs

.PHONY: setup system-deps demo docs-pictures test test-fast bench clean

setup: $(STAMP)

system-deps:
	@need="$(APT_PACKAGES)"; \
	ldconfig -p | grep -q libOSMesa && need=""; \
	command -v chromium-headless-shell >/dev/null || command -v chromium >/dev/null || need="$$need $(BROWSER_PACKAGE)"; \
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
	$(PY) -m pip install -q -e '.[test,train,notebook]'
	$(PY) -m pip install -q --no-deps PyOpenGL==3.1.10
	$(PY) -c "import torch, pyrender, OpenGL; print('[setup] torch', torch.__version__, '| PyOpenGL', OpenGL.__version__)"
	touch $(STAMP)

# The demo's frames: 12 dense synthetic frames (about 50 moderate cars, enough for AP to mean
# something), fitted by fit-kitti's default one single-thread worker a core.
DEMO_FIT = $(VENV)/bin/fit-kitti --kitti-root $(OUT)/demo/synth/training --split $(OUT)/demo/synth/ImageSets/val.txt \
  --detections $(OUT)/demo/synth/training/detections.json --depth $(OUT)/demo/synth/training/depth --out $(OUT)/demo/fit --viz
BROWSER = $$(command -v chromium-headless-shell || command -v chromium)

demo: setup
	PYOPENGL_PLATFORM=osmesa $(VENV)/bin/make-cars --out $(OUT)/demo/cars --count 12 --seed 424242 --sheet 12
	PYOPENGL_PLATFORM=osmesa $(VENV)/bin/synth-kitti --out $(OUT)/demo/synth --frames 12 --seed 7 --cars $(OUT)/demo/cars --noise default --config dense
	rm -rf $(OUT)/demo/fit
	PYOPENGL_PLATFORM=osmesa $(DEMO_FIT)
	$(VENV)/bin/eval-kitti --gt $(OUT)/demo/synth/training/label_2 --pred $(OUT)/demo/fit/data --split $(OUT)/demo/synth/ImageSets/val.txt \
	  --iou 0.7 0.5 --json $(OUT)/demo/eval.json --plot $(OUT)/demo/eval_plots --detections $(OUT)/demo/synth/training/detections.json
	rm -rf $(OUT)/demo/lifted
	$(VENV)/bin/lift-kitti --kitti-root $(OUT)/demo/synth/training --split $(OUT)/demo/synth/ImageSets/val.txt \
	  --detections $(OUT)/demo/synth/training/detections.json --depth $(OUT)/demo/synth/training/depth --out $(OUT)/demo/lifted --no-progress
	$(VENV)/bin/eval-kitti --gt $(OUT)/demo/synth/training/label_2 --pred $(OUT)/demo/lifted/data --split $(OUT)/demo/synth/ImageSets/val.txt \
	  --iou 0.7 0.5 --json $(OUT)/demo/eval_lifted.json
	$(BROWSER) --no-sandbox --disable-gpu --hide-scrollbars --virtual-time-budget=5000 --window-size=1400,1500 \
	  --screenshot=$(abspath $(OUT))/demo/report.png file://$(abspath $(OUT))/demo/fit/report.html 2> /dev/null
	MONODR_WEIGHTS=bundled MONODR_OUTPUTS=$(OUT)/demo/notebook PYOPENGL_PLATFORM=osmesa $(PY) -c "import nbclient, nbformat; \
	  nb = nbformat.read('notebooks/latent_interpolation.ipynb', as_version=4); \
	  nbclient.NotebookClient(nb, timeout=600, resources={'metadata': {'path': '.'}}).execute(); \
	  nbformat.write(nb, '$(OUT)/demo/latent_interpolation.ipynb')"
	@echo; echo "demo report (open in a browser): $(OUT)/demo/fit/report.html (a picture of it: $(OUT)/demo/report.png)"; echo "demo outputs:"; \
	  echo "  $(OUT)/demo/fit/data/*.txt          fitted KITTI labels (eval table above; $(OUT)/demo/eval.json)"; \
	  echo "  $(OUT)/demo/fit/viz/*.png           renders and 3D boxes over each frame, bird's-eye views (green truth, red fits)"; \
	  echo "  $(OUT)/demo/fit/viz/*.glb           each frame's fitted cars, posed in metres, as one glTF scene"; \
	  echo "  $(OUT)/demo/lifted/data/*.txt       the same frames lifted at once by the bundled lifter (lift-kitti; $(OUT)/demo/eval_lifted.json)"; \
	  echo "  $(OUT)/demo/notebook/*.png          latent interpolation grids from the bundled prior"; \
	  echo "  $(OUT)/demo/latent_interpolation.ipynb  the executed notebook"; \
	  echo "  $(OUT)/demo/cars/contact_sheet.png  the procedural cars the frames were made of"

# docs/report.png, the README's picture, is the demo's report: remade here, never by hand.
docs-pictures: demo
	cp $(OUT)/demo/report.png docs/report.png

test: setup
	$(VENV)/bin/ruff check .
	PYOPENGL_PLATFORM=osmesa $(PY) -m pytest -q -n 2 tests

# The quick part of the suite (no test marked slow): for the edit-run loop, not for CI.
test-fast: setup
	PYOPENGL_PLATFORM=osmesa $(PY) -m pytest -q -n 2 -m "not slow" tests

bench: setup
	PYOPENGL_PLATFORM=osmesa $(PY) benchmarks/bench_render.py --out $(OUT)/bench
	$(PY) benchmarks/bench_eval.py

clean:
	rm -rf $(VENV) $(OUT) *.egg-info
