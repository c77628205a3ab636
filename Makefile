# Fiber Studio: `make run` sets up and runs the main job, `make test` sets up and runs every test.
PY      ?= python3
VENV    ?= .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed
XVFB    := xvfb-run -a -s "-screen 0 1280x1024x24 -noreset"

.PHONY: run test bench screenshots lint setup system-deps clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e ".[gui,sweep,test]"
	touch $(STAMP)

setup: $(STAMP)

# Debian packages for the Qt window under Xvfb (GUI tests) and for off-screen VTK (EGL/Mesa).
system-deps:
	@if ! command -v xvfb-run >/dev/null 2>&1 || ! ldconfig -p | grep -q libxcb-cursor.so.0 || ! ldconfig -p | grep -q libEGL.so.1; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq xvfb xauth libxcb-cursor0 \
	      libegl1 libgl1 libosmesa6 libxkbcommon-x11-0 libxcb-icccm4 libxcb-image0 libxcb-keysyms1 \
	      libxcb-randr0 libxcb-render-util0 libxcb-shape0 libxcb-xinerama0 libxcb-xkb1 libdbus-1-3 \
	      libfontconfig1 fonts-dejavu-core >/dev/null; \
	  else echo "note: install xvfb libxcb-cursor0 libegl1 (Debian) for the GUI tests"; fi; \
	fi

# The main job: the desktop app where there is a display, else the headless Table I (beta = 1) packing.
run: $(STAMP)
	@if [ -n "$$DISPLAY" ] && $(BIN)/python -c "import fiberstudio.gui" 2>/dev/null; then \
	  $(BIN)/fiberstudio gui --preset table1-beta1; \
	else \
	  echo "no display: running the headless default job (fiberstudio pack --preset table1-beta1 -o out/table1-beta1)"; \
	  $(BIN)/fiberstudio pack --preset table1-beta1 -o out/table1-beta1; \
	fi

test: $(STAMP) system-deps
	$(XVFB) $(BIN)/python -m pytest -q

# the benchmarks also time LAMMPS (PyPI build, about 370 MB with its MPI) next to the packing step
$(VENV)/.reference: $(STAMP)
	$(BIN)/python -m pip install -q -e ".[reference]"
	touch $(VENV)/.reference

bench: $(STAMP) $(VENV)/.reference system-deps
	$(BIN)/python -m benchmarks

screenshots: $(STAMP) system-deps
	$(BIN)/python -m fiberstudio.screenshots --out screenshots

lint: $(STAMP)
	$(BIN)/ruff check engine fiberstudio tests benchmarks
	$(BIN)/lint-imports

clean:
	rm -rf $(VENV) out .pytest_cache
