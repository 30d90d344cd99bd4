# Two commands on a fresh machine: `make demo` and `make test`. Both build .venv first (idempotent).
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# DDS isolation for everything started from here (DESIGN.md); tests pick their own random ROS_DOMAIN_ID.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export MPLBACKEND ?= Agg

.PHONY: venv sysdeps test lint unit integration demo demo-identify bench colcon clean firmware flash

venv: $(STAMP)

$(STAMP): requirements.lock setup.py setup.cfg package.xml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check pip==26.3
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.lock
	# PEP 660 editable install: console scripts land in .venv/bin (setup.py develop would honour setup.cfg's
	# colcon script_dir and put them in .venv/lib/airdamper_rig instead)
	$(PY) -m pip install --quiet --disable-pip-version-check --use-pep517 --no-deps --no-build-isolation -e .
	# compile the plant's numba code once (cached in airdamper_rig/model/__pycache__), not in the first node
	$(PY) -c "import airdamper_rig.model.plant"
	# and the package's bytecode: with PYTHONDONTWRITEBYTECODE set (as on CI's machines) every node process
	# would compile it again (0.05-0.3 s of CPU per process start)
	$(PY) -m compileall -q airdamper_rig
	touch $(STAMP)

# Debian packages of sysdeps.txt (toolchains, simulators, browsers the tests drive); apt-get when root.
sysdeps:
	scripts/sysdeps.sh

# The board firmware (ATmega328P @ 16 MHz: Uno / Nano) and its simavr harnesses in firmware/build/, with the
# flash and RAM use of each image (docs/firmware.md). The firmware tests build it themselves.
firmware:
	$(MAKE) -C firmware

# make flash BOARD=lvdt|cam_motor|pressure PORT=/dev/ttyACM0 [NAME=lvdt_base]: avrdude through the bootloader
flash:
	$(MAKE) -C firmware flash BOARD="$(BOARD)" PORT="$(PORT)" NAME="$(NAME)"

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy  # mypy.ini: strict on the pure layers

# pytest exits 5 when it collects no test: make treats that as a failure, as it should.
# Two xdist workers (three saturated the 2-core machine: pressure loops missed frames): the `graph` tests in two lanes (xdist groups, one graph at a time each), everything
# else on any worker (docs/performance.md, "Test time"). PYTEST_WORKERS=0 runs the suite in one process.
PYTEST_WORKERS ?= 2
PARALLEL := $(if $(filter 0,$(PYTEST_WORKERS)),,-n $(PYTEST_WORKERS) --dist loadgroup)

test: sysdeps lint
	$(VENV)/bin/pytest $(PARALLEL)

# the inner loop: the pure layers only (no ROS process), without the long ones (`slow`: test/unit_lane.py,
# every one of them runs in `make test`), under a minute
unit: venv sysdeps
	$(VENV)/bin/pytest $(PARALLEL) -m "not integration and not slow"

integration: venv sysdeps
	$(VENV)/bin/pytest $(PARALLEL) -m integration

demo: venv
	$(VENV)/bin/airdamper demo

# Identify a simulated rig that differs from nominal and tune it (docs/identification.md): runs/tune-*/ gets
# fit.png (identified model beside the measured curves), tune.png and tune.json. Starts at 1.2 bar.
demo-identify: venv
	$(VENV)/bin/airdamper tune --sim --criterion hinf --params config/sim_stiff_rig.yaml --identify-pa 120000,350000

# Peers that must stay out of the runtime deps (e.g. sdynpy pulls PyQt5/vtk) go in with --no-deps here.
bench: venv
	test ! -s bench/requirements-nodeps.txt || $(PY) -m pip install --quiet --no-deps -r bench/requirements-nodeps.txt
	$(PY) -m bench.run $(ARGS)

colcon: venv
	rm -rf build/colcon install/colcon log/colcon
	$(VENV)/bin/colcon --log-base log/colcon build --base-paths . --build-base build/colcon --install-base install/colcon
	# the plant's numba code compiled once into the install (as make venv does), not at sim_plant's first start
	PYTHONPATH="$$(ls -d install/colcon/airdamper_rig/lib/python3*/site-packages \
	  install/colcon/airdamper_rig/local/lib/python3*/dist-packages 2>/dev/null | head -1)" \
	  $(PY) -c "import airdamper_rig.model.plant"

clean:
	rm -rf build install log .pytest_cache .ruff_cache runs firmware/build

# Architecture measures recomputed from the source (scripts/arch.py): import cycles, rclpy imports outside
# nodes/ bringup/ cli/ rosclient.py, private rclpy attributes outside nodes/rclpy_adapter.py. Exit 1 while
# any count is above 0.
.PHONY: arch
arch: venv
	$(PY) scripts/arch.py
