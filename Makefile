# vesph: `make run` and `make test` each do all their set-up on a fresh machine.
PY      ?= python3
VENV    := .venv
VPY     := $(VENV)/bin/python
PIP     := $(VPY) -m pip
JOBS    ?= $(shell nproc 2>/dev/null || echo 2)
RUN_DIR ?= runs/sphere
# The built-in sphere drop at a resolution that finishes in a few minutes on two cores.
RUN_ARGS ?= --set simulation.dp=0.015 --end-time 1.2

.PHONY: all venv install system-deps run test test-cpp test-py bench validate format clean

all: install

$(VENV)/.deps: pyproject.toml Makefile
	$(PY) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q "scikit-build-core>=0.10" "nanobind>=2.0" numpy pydantic rich \
	    pytest hypothesis moderngl pillow imageio imageio-ffmpeg matplotlib mpi4py mpich \
	    vtk pysplashsurf trimesh
	touch $@

venv: $(VENV)/.deps

# Incremental: scikit-build-core keeps its CMake build in build/<wheel tag>.
install: venv
	CMAKE_BUILD_PARALLEL_LEVEL=$(JOBS) $(PIP) install -q --no-build-isolation --no-deps .

system-deps:
	bash scripts/install-system-deps.sh

run: install system-deps
	$(VENV)/bin/vesph run $(RUN_ARGS) --out $(RUN_DIR)
	$(VENV)/bin/vesph render $(RUN_DIR)

test-cpp:
	cmake -S . -B build/cpp-tests -DVESPH_BUILD_TESTS=ON -DVESPH_PYTHON=OFF \
	    -DVESPH_CUDA=OFF -DCMAKE_BUILD_TYPE=Release > /dev/null
	cmake --build build/cpp-tests -j $(JOBS)
	cd build/cpp-tests && ctest --output-on-failure

test-py: install system-deps
	$(VPY) -m pytest -q

test: test-cpp test-py

bench: install
	$(VENV)/bin/vesph bench

validate: install
	$(VPY) -m vesph.validate

format:
	clang-format -i cpp/include/vesph/*/*.h cpp/src/*.cpp cpp/src/*/*.cpp cpp/src/*/*.cu \
	    cpp/src/*/*.cuh cpp/src/*/*.h tests/cpp/*.cpp

clean:
	rm -rf build $(VENV) runs
