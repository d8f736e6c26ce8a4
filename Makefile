# Two commands on a fresh machine with Python >= 3.11 and make:
#   make demo   - creates .venv, installs safe-handover, runs the handover demo
#   make test   - creates .venv, installs safe-handover[test], runs the test suite
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
DEMO_ARGS ?=

.PHONY: demo test install system-deps bench reliability soak clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[test]'
	$(BIN)/handover model compile
	touch $@

# pyrealsense2 (the RealSense tests) needs Debian's libusb-1.0-0; installed here when
# this runs as root with apt, otherwise named so that a person can install it.
system-deps:
	@if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	    (apt-get install -y -qq libusb-1.0-0 >/dev/null 2>&1 || \
	     (apt-get update -qq >/dev/null && apt-get install -y -qq libusb-1.0-0 >/dev/null)); \
	  else echo "note: install libusb-1.0-0 (Debian/Ubuntu) for the RealSense tests"; fi; \
	fi

install: $(VENV)/.installed

demo: install
	$(BIN)/handover demo $(DEMO_ARGS)

# The unit tests (CPU-bound; none starts a robot stand-in or a daemon) on two workers;
# then the integration tests one at a time: each starts a real-time loop, a robot
# stand-in and Zenoh peers that two at once on a 2-core machine would starve (a stalled
# rt loop is MOTN-603 at the emulator). Both halves run; either failing fails.
test: install system-deps
	$(BIN)/python -m pytest -q -m "not integration" -n 2; unit=$$?; \
	$(BIN)/python -m pytest -q -m integration; integration=$$?; \
	test $$unit = 0 && test $$integration = 0

bench: install
	for b in distance control stream kinova loop adapt qos; do $(BIN)/handover bench $$b --json; done

# the full reliability suite (scenarios, faults, bad input, hosts, security) with the
# large counts; writes reliability.json and fails unless the bar is met
reliability: install system-deps
	$(BIN)/python -m handover.bench.reliability --output reliability.json

soak: install
	$(BIN)/handover bench soak --minutes 30 --json

clean:
	rm -rf $(VENV) build *.egg-info handover-demo reliability.json
