# Two commands matter on a fresh machine: `make demo` and `make test`.
# Both create/refresh .venv and install what they need (Debian packages too, when root).
VENV    ?= .venv
PY      := $(VENV)/bin/python
PIP     := $(VENV)/bin/pip
STAMP   := $(VENV)/.installed
export PYOPENGL_PLATFORM ?= egl
export MPLBACKEND ?= Agg

.PHONY: help venv system-deps test test-all demo bench lint clean

help:
	@echo "make demo      evaluate the shipped Gear weights at 4/8 views, infer, and a short training run"
	@echo "make test      default test suite (fast)"
	@echo "make test-all  all tests including @pytest.mark.slow"
	@echo "make bench     solver, model and renderer benchmarks"
	@echo "make lint      ruff"

# Debian packages: Mesa's EGL/OpenGL (llvmpipe) for offscreen rendering; g++ for
# torch.compile's CPU kernels (trainer.compile=true, the shipped training recipe).
system-deps:
	@if [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
	  if ! dpkg -s libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libgles2 g++ >/dev/null 2>&1; then \
	    (apt-get update -qq || true) && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
	      libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libgles2 libglu1-mesa g++ >/dev/null; \
	  fi; \
	else echo "system-deps: not root or no apt-get; make sure Mesa EGL (libegl1, libgl1-mesa-dri) is installed"; fi

$(PY):
	python3 -m venv $(VENV)

$(STAMP): pyproject.toml | $(PY)
	$(PIP) install -q --upgrade pip >/dev/null 2>&1 || true
	$(PIP) install -q "torch==2.13.0"
	$(PIP) install -q -e ".[dev,baselines]"
	@touch $(STAMP)

venv: system-deps $(STAMP)

test: venv
	$(PY) -m pytest -q -n 2 -p no:cacheprovider || [ $$? -eq 5 ]

test-all: venv
	$(PY) -m pytest -q -n 2 -p no:cacheprovider -m "" || [ $$? -eq 5 ]

demo: venv
	$(PY) scripts/demo.py

bench: venv
	$(PY) scripts/bench_solver.py
	$(PY) scripts/bench_model.py
	$(PY) scripts/bench_render.py

lint: venv
	$(VENV)/bin/ruff check .

clean:
	rm -rf outputs multirun .pytest_cache
