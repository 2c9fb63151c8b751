# Two commands do everything on a fresh machine with Python >= 3.11 and make:
#   make demo   set up .venv, install graphloc, run the main job on shipped data
#   make test   set up .venv, install graphloc with its dev tools (and ROS 1, as root on
#               Debian), run the tests
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin

# The extras: the test tools, the replay's ffmpeg, and the ROS 2 node's where
# pyproject.toml has that extra.
EXTRAS := dev,animate$(shell grep -q '^ros2 *=' pyproject.toml && echo ,ros2)

# What tests/ros needs from Debian: roscore, rospy, tf2_ros and the messages.
ROS1_DEBS := ros-core python3-nav-msgs python3-sensor-msgs python3-geometry-msgs \
             python3-tf2-ros python3-tf2-msgs python3-diagnostic-msgs

.PHONY: demo test ros1 lint bench clean

$(BIN)/graphloc: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[$(EXTRAS)]'
	touch $@

demo: $(BIN)/graphloc
	$(BIN)/graphloc demo -o demo-output

# PYTEST_ARGS: a part of the suite, e.g. `make test PYTEST_ARGS=tests/ros`. The whole suite
# runs in two passes: all but the live nodes spread over two cores (pytest-xdist, a module to
# a worker, so a module's shared runs are made once), then the live nodes with nothing else
# running (their latency and replay figures are the machine's): the ROS 1 and the ROS 2 node
# side by side, a core each. OpenBLAS's own threads, one per core in each of the two
# workers, fought over the two cores: one BLAS thread each took the first pass from 441-490 s
# to 378 s (a batch_fixed_lag test, dense inversions, from 33 s to under 2 s).
test: $(BIN)/graphloc ros1
ifeq ($(strip $(PYTEST_ARGS)),)
	OPENBLAS_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2 --dist loadscope --ignore=tests/ros --ignore=tests/ros2
	$(BIN)/python -m pytest -q -n 2 --dist loadfile tests/ros tests/ros2
else
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)
endif

# ROS 1 from Debian for tests/ros, installed when it can be (root on Debian). Where it
# cannot, or apt-get fails, those tests are skipped and pytest's summary says why;
# GRAPHLOC_ROS_TESTS=0 skips them (and this), =1 makes them required.
ros1:
	@if [ "$$GRAPHLOC_ROS_TESTS" = 0 ] || command -v roscore >/dev/null; then :; \
	elif [ "$$(id -u)" != 0 ] || [ ! -f /etc/debian_version ]; then \
	  echo "ROS 1 is not installed and cannot be here (needs root on Debian): tests/ros skipped"; \
	else \
	  echo "installing ROS 1 from Debian for tests/ros: $(ROS1_DEBS)"; \
	  { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	      --no-install-recommends $(ROS1_DEBS) >/dev/null; } \
	  || echo "apt-get could not install ROS 1: tests/ros skipped"; \
	fi

# ruff on the code, tests, benchmarks and notebook scripts; mypy on graphloc/ (pyproject.toml)
lint: $(BIN)/graphloc
	$(BIN)/ruff check .
	$(BIN)/mypy

bench: $(BIN)/graphloc
	for b in benchmarks/bench_*.py; do $(BIN)/python $$b || exit 1; done

clean:
	rm -rf $(VENV) demo-output .pytest_cache
