# The README's first two commands: `make demo` and `make test`. Each sets up what it needs.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
# PoCL's compiled-kernel cache, inside the checkout so that CI's runs reuse it.
export POCL_CACHE_DIR ?= $(CURDIR)/.cache/pocl

.PHONY: demo test setup llvm pocl oclgrind chromium keys golden clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

# Mitsuba's fast CPU variant (llvm) needs libLLVM >= 16; Debian 12's default 15 crashes it.
# Installed when we can (root with apt-get); without it the renderer falls back to the scalar
# variant and says so.
llvm:
	@ls /usr/lib/*/libLLVM.so.1[6-9]* /usr/lib/*/libLLVM-1[6-9].so /usr/lib/llvm-1[6-9]/lib/libLLVM*.so* >/dev/null 2>&1 \
	|| { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	     && { apt-get install -y -q libllvm19 >/dev/null 2>&1 || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q libllvm19 >/dev/null 2>&1; }; } \
	     || echo "note: libLLVM >= 16 not installed (apt-get install libllvm19): rendering uses Mitsuba's slower scalar variant"; }

# PyPI's PoCL 3.0 (LLVM 14) cannot build kernels for a CPU its LLVM does not know (AMD Zen 5:
# "unknown target CPU 'generic'"); Debian's PoCL 3.1 picks its kernel library by the CPU's features.
# Installed only where no device builds (clsway.runtime.build_failure), so a machine keeps one PoCL.
pocl: $(BIN)/.installed
	@$(BIN)/python -c "from clsway.runtime import select_device; select_device()" 2>/dev/null \
	|| { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	     && { apt-get install -y -q pocl-opencl-icd >/dev/null 2>&1 || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q pocl-opencl-icd >/dev/null 2>&1; }; } \
	     || echo "note: no OpenCL device here builds kernels; install Debian's pocl-opencl-icd (see clsway devices)"; }

# Oclgrind checks every kernel's memory accesses in the test suite (tests/test_oclgrind.py).
oclgrind:
	@command -v oclgrind >/dev/null \
	|| { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	     && { apt-get install -y -q oclgrind >/dev/null 2>&1 || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q oclgrind >/dev/null 2>&1; }; } \
	     || echo "note: oclgrind not installed (apt-get install oclgrind): the kernel memory checks will be skipped"; }

# Debian's Chromium, which the editor's browser tests drive through Playwright (tests/test_editor.py;
# never `playwright install`, which downloads a browser of its own). Without it they are skipped.
chromium:
	@command -v chromium >/dev/null \
	|| { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null \
	     && { apt-get install -y -q chromium >/dev/null 2>&1 || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium >/dev/null 2>&1; }; } \
	     || echo "note: chromium not installed (apt-get install chromium): the editor's browser tests will be skipped"; }

setup: $(BIN)/.installed llvm pocl oclgrind

# Simulate the default scene, render its first second to EXR frames in out/ and tone-map them into
# out/forest.mp4: under 10 minutes from a fresh clone on 2 cores (docs/benchmarks.md, "The demo").
# Fewer frames keep each frame's look, where 320x180 or 8 spp with the denoiser lose it
# (docs/demo_tradeoff.png); DEMO_FRAMES=1-48 gives the scene's whole two seconds.
DEMO_FRAMES ?= 1-24
DEMO_RESOLUTION ?= 480x270
DEMO_SPP ?= 16
demo: setup
	$(BIN)/clsway run scenes/forest.toml --cache out/forest_cache -o 'out/forest.####.exr' --frames $(DEMO_FRAMES) --resolution $(DEMO_RESOLUTION) --spp $(DEMO_SPP)
	$(BIN)/clsway preview scenes/forest.toml --exr 'out/forest.####.exr' --mp4 out/forest.mp4
	@echo
	@echo "The demo is done:"
	@echo "  out/forest.mp4                  the frames as a movie: open it in any video player"
	@echo "  out/forest.####.exr             the frames, multilayer EXRs (beauty, depth, normals, mattes, motion"
	@echo "                                  vectors, Cryptomatte): Nuke, Blender's compositor, or clsway preview"
	@echo "  out/forest_cache/               the simulation: clsway render, clsway usd (for Blender, Houdini, Maya)"
	@echo "Draw your own wind road: .venv/bin/clsway edit scenes/forest.toml"

# One worker per core, a test file per worker (its module fixtures are built once): the suite is
# mostly single-threaded Python, NumPy and Mitsuba between kernel launches.
# Then the lattice, stage and simulation tests again with the lattice lanes the device does not
# default to (1: a GPU's, a particle a work-item; 8: a CPU's): both configurations are proven on PoCL
# (tests/test_lanes.py steps 1, 8 and 16 lanes side by side in the first pass).
TEST_WORKERS ?= 2
LANE_TESTS = tests/test_lattice_physics.py tests/test_stages.py tests/test_lattice.py tests/test_wind.py \
	tests/test_wind_sim.py tests/test_sim_cache.py tests/test_tiles.py tests/test_gusts.py tests/test_watchdog.py
test: setup chromium
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile
	CLSWAY_LATTICE_LANES=$$($(BIN)/python -c "from clsway.runtime import get_backend; print({1: 8, 8: 1, 16: 1}[get_backend().lattice_lanes])") \
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile $(LANE_TESTS)

# docs/keys.md is generated from the key declarations (tests/test_scene.py fails when it is stale).
keys: $(BIN)/.installed
	{ sed -n '1,/^| key /p' docs/keys.md | sed '$$d'; $(BIN)/clsway keys; } > docs/keys.md.new && mv docs/keys.md.new docs/keys.md

# The golden data of tests/test_golden.py; commit a change to it only with the reason.
golden: setup
	$(BIN)/python tests/golden/make_golden.py

clean:
	rm -rf $(VENV) out .cache .pytest_cache
