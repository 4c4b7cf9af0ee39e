# microsteer: `make run` starts microsteer on the digital twin; `make test` runs every test.
# Both install what a fresh Debian machine lacks (system packages via apt-get, with sudo when
# not root), so nothing needs installing by hand.

SHELL := /bin/bash
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

# Build: OpenCV and the libclang its bindings are generated with; libudev for serial ports;
# Mesa's Vulkan drivers (with the Vulkan loader) for the authority map's wgpu shaders: lavapipe
# runs them on the CPU when the machine has no GPU (run and test both use it); Aravis for GenICam
# cameras (its pkg-config file requires libusb's).
SYSTEM_PACKAGES := libopencv-dev clang libclang-dev pkg-config libudev-dev mesa-vulkan-drivers \
	libaravis-dev libusb-1.0-0-dev
# Tests only: Debian's chromium for the browser tests (driven by playwright-core from npm);
# aravis-tools for Aravis's simulated GigE Vision camera (arv-fake-gv-camera-0.8, on loopback).
TEST_PACKAGES := chromium aravis-tools

CARGO ?= cargo

.PHONY: all run test deps test-deps node-deps web-deps build e2e bench lint fmt clean robustness \
	firmware firmware-deps hil hil-deps pytest py-deps fuzz-deps fuzz-api fuzz-api-quick smoke \
	identify-field

# The browser tests (tests/e2e/), run one file at a time against the real server on the twin.
E2E_TESTS := $(sort $(wildcard tests/e2e/*.test.mjs))

all: build

# Install the missing Debian packages among $(1); `apt-get update` once, only when needed.
define apt_install
	@missing=""; for p in $(1); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
		echo "installing system packages:$$missing"; \
		$(SUDO) apt-get update -qq && \
		$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; \
	fi
endef

deps:
	$(call apt_install,$(SYSTEM_PACKAGES))

test-deps: deps
	$(call apt_install,$(TEST_PACKAGES))

# Node.js and npm: the machine's, else Debian's.
node-deps:
	@if ! command -v node >/dev/null || ! command -v npm >/dev/null; then \
		echo "installing system packages: nodejs npm"; \
		$(SUDO) apt-get update -qq && \
		$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq nodejs npm; \
	fi

# The page's npm packages (uplot; playwright-core for the tests) into web/node_modules, served at
# /vendor; reinstalled when web/package-lock.json changes.
web-deps: node-deps
	@if [ ! -f web/node_modules/.package-lock.json ] || [ web/package-lock.json -nt web/node_modules/.package-lock.json ]; then \
		cd web && npm ci --no-audit --no-fund; \
	fi

# The page and its vendored npm files are built into the release binary (build.rs refuses a
# build without them), so web-deps comes first.
build: deps web-deps
	$(CARGO) build --release --locked

run: build
	./target/release/microsteer serve

# The release binary copied alone into an empty folder starts on its built-in configuration and
# serves the page built into it (tests/anywhere.rs; `cargo test` runs the same test on the
# debug build, which reads the page from web/). Not part of `make test`: it needs the release
# build, which takes as long again as the test build.
smoke: test-deps build
	MICROSTEER_BIN=$(CURDIR)/target/release/microsteer $(CARGO) test --locked --test tests -- anywhere::

test: test-deps web-deps
	$(MAKE) --no-print-directory lint
	$(CARGO) test --locked
	$(MAKE) --no-print-directory hil
	$(MAKE) --no-print-directory e2e
	$(MAKE) --no-print-directory pytest
	$(MAKE) --no-print-directory fuzz-api-quick

# The whole robustness sweep (issue 25): every scenario x the step at 10, 30 and 100 Hz, the
# circle, the figure-eight and the smooth square, 10 seeds each, on every core, with the
# release build; report, JSON and pass-rate heat maps in out/robustness/. `make test` runs a
# bounded version (tests/experiments.rs). ROBUSTNESS_ARGS narrows it (--scenarios, --only,
# --setups, --seeds).
ROBUSTNESS_ARGS ?=
robustness: build
	./target/release/microsteer reproduce --robustness --out out/robustness $(ROBUSTNESS_ARGS)

# Field self-calibration on the twin (issue 26, item 3; simulated), the issue's per-coil spreads
# (gains 2 %, tilts 1.5 deg, offsets 500 um per axis) on the harder twin, one run per seed on
# the default 3 x 3 grid; each run's table and JSON go to out/identify-field/ (nothing is saved
# to the data directory). `make test` runs a 2 x 2 grid, one seed (tests/field_calibration.rs).
IDENTIFY_SEEDS ?= 1 2 3 4 5
identify-field: build
	mkdir -p out/identify-field
	for seed in $(IDENTIFY_SEEDS); do \
		./target/release/microsteer identify --field --seed $$seed --coil-gain-sigma 0.02 \
			--coil-tilt-sigma-deg 1.5 --coil-offset-sigma-um 500 --json \
			--out out/identify-field/field_calibration_seed$$seed.toml \
			> out/identify-field/seed$$seed.json || echo "seed $$seed: not saved (see its JSON)"; \
	done

# Browser tests only: screenshots and fps.json go to target/e2e/. Node's WebSocket (a flag on
# Node 20) is for Foxglove's own protocol client in foxglove.test.mjs. The binary is the one
# `cargo test` builds (same features as the test build), so after `cargo test` nothing is
# rebuilt; a plain `cargo build` would recompile every dependency without the dev features.
e2e: test-deps web-deps
	$(CARGO) test --locked --no-run
	node --experimental-websocket --test --test-concurrency=1 --test-timeout=600000 $(E2E_TESTS)

# The Python client (clients/python/) and its tests against the real server: a venv under
# target/pyenv with the client and its test dependencies from PyPI (reinstalled when
# pyproject.toml changes); the server binary is the test build's, as for e2e.
PYENV := target/pyenv
py-deps:
	@python3 -m venv --help >/dev/null 2>&1 && python3 -c 'import ensurepip' 2>/dev/null || { \
		echo "installing system packages: python3 python3-venv"; \
		$(SUDO) apt-get update -qq && \
		$(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3 python3-venv; }
	@[ -x $(PYENV)/bin/python ] || python3 -m venv $(PYENV)
	@if [ ! -f $(PYENV)/.installed ] || [ clients/python/pyproject.toml -nt $(PYENV)/.installed ]; then \
		$(PYENV)/bin/pip install -q --disable-pip-version-check -e 'clients/python[test]' && touch $(PYENV)/.installed; \
	fi

pytest: deps py-deps
	$(CARGO) test --locked --no-run
	$(PYENV)/bin/python -m pytest -q clients/python/tests

# API fuzzing from the OpenAPI document (tests/fuzz/): Schemathesis, pinned in
# tests/fuzz/requirements.txt, in the same venv, against the test build's server on the twin,
# every operation, every check (--checks all, the stateful phase included). The bounded run
# (15 examples per operation, seed 1, one worker; about 2-4 min on 2 cores) is part of
# `make test`; `make fuzz-api` runs longer (200 examples, then fuzzing and stateful testing
# repeat until 20 min are spent). Reports: target/fuzz-api/junit.xml.
fuzz-deps: py-deps
	@if [ ! -f $(PYENV)/.fuzz-installed ] || [ tests/fuzz/requirements.txt -nt $(PYENV)/.fuzz-installed ]; then \
		$(PYENV)/bin/pip install -q --disable-pip-version-check -r tests/fuzz/requirements.txt && touch $(PYENV)/.fuzz-installed; \
	fi

fuzz-api-quick: deps fuzz-deps
	$(CARGO) test --locked --no-run
	$(PYENV)/bin/python tests/fuzz/run_schemathesis.py --max-examples 15 --seed 1 --budget-s 1200

fuzz-api: deps fuzz-deps
	$(CARGO) test --locked --no-run
	$(PYENV)/bin/python tests/fuzz/run_schemathesis.py --max-examples 200 --seed 2 --max-time 1200 --budget-s 2400

# ---- the coil firmware (firmware/microsteer_coils) for an Arduino Uno: ATmega328P, 16 MHz -------
# Debian's avr-gcc, avr-libc and Arduino AVR core; the sketch is compiled with -Wall -Wextra
# -Werror, the core's own sources with its own (IDE default) flags, warnings not shown (-w),
# so warnings in the core's sources are tolerated, never in the sketch. Debian's gcc-avr 5.4
# defines DECIMAL_DIG for C99 only, which WString.cpp needs in C++ too: given on the command line.
FIRMWARE_PACKAGES := gcc-avr avr-libc arduino-core-avr
FW_DIR := target/firmware
FW_OBJ := $(FW_DIR)/obj
FW_SKETCH := firmware/microsteer_coils/microsteer_coils.ino
ARDUINO_AVR := /usr/share/arduino/hardware/arduino/avr
ARDUINO_CORE := $(ARDUINO_AVR)/cores/arduino
ARDUINO_WIRE := $(ARDUINO_AVR)/libraries/Wire/src
FW_MCU := atmega328p
FW_F_CPU := 16000000L
FW_DEFS := -mmcu=$(FW_MCU) -DF_CPU=$(FW_F_CPU) -DARDUINO=10807 -DARDUINO_AVR_UNO -DARDUINO_ARCH_AVR
FW_INCLUDES := -I$(ARDUINO_CORE) -I$(ARDUINO_AVR)/variants/standard \
	-I$(ARDUINO_WIRE) -I$(ARDUINO_WIRE)/utility
FW_CFLAGS := -g -Os -ffunction-sections -fdata-sections $(FW_DEFS) $(FW_INCLUDES)
FW_CXXFLAGS := $(FW_CFLAGS) -std=gnu++11 -fno-exceptions -fno-threadsafe-statics
# The core and Wire, as the IDE builds them (file lists taken when the target runs, so a fresh
# machine installs the packages first).
FW_CORE_SRC = $(wildcard $(ARDUINO_CORE)/*.c $(ARDUINO_CORE)/*.cpp $(ARDUINO_CORE)/*.S) \
	$(ARDUINO_WIRE)/Wire.cpp $(ARDUINO_WIRE)/utility/twi.c

firmware-deps:
	$(call apt_install,$(FIRMWARE_PACKAGES))

# target/firmware/microsteer_coils.elf (run by the HIL tests) and .hex (for avrdude).
firmware: firmware-deps
	@$(MAKE) --no-print-directory $(FW_DIR)/microsteer_coils.hex

$(FW_DIR)/microsteer_coils.hex: $(FW_DIR)/microsteer_coils.elf
	avr-objcopy -O ihex -R .eeprom $< $@
	@avr-size -C --mcu=$(FW_MCU) $< | grep -E 'Program|Data'

$(FW_DIR)/microsteer_coils.elf: $(FW_SKETCH) Makefile
	@mkdir -p $(FW_OBJ)
	@set -e; objs=""; for src in $(FW_CORE_SRC); do \
		obj=$(FW_OBJ)/core_$$(basename $$src).o; objs="$$objs $$obj"; \
		if [ ! -f $$obj ] || [ $$src -nt $$obj ]; then \
			case $$src in \
				*.c) avr-gcc -c -w -std=gnu11 $(FW_CFLAGS) $$src -o $$obj ;; \
				*.cpp) avr-g++ -c -w $(FW_CXXFLAGS) -DDECIMAL_DIG=__DECIMAL_DIG__ $$src -o $$obj ;; \
				*.S) avr-gcc -c -x assembler-with-cpp $(FW_DEFS) $(FW_INCLUDES) $$src -o $$obj ;; \
			esac; \
		fi; \
	done; \
	rm -f $(FW_OBJ)/core.a; avr-ar rcs $(FW_OBJ)/core.a $$objs
	avr-g++ -c -Wall -Wextra -Werror $(FW_CXXFLAGS) -x c++ -include Arduino.h $(FW_SKETCH) \
		-o $(FW_OBJ)/microsteer_coils.o
	avr-gcc -Wall -Wextra -Werror -Os -mmcu=$(FW_MCU) -Wl,--gc-sections -o $@ \
		$(FW_OBJ)/microsteer_coils.o $(FW_OBJ)/core.a -lm

# ---- hardware in the loop: the firmware's ELF on a simulated Uno (simavr), tests/hil/ ----------
HIL_PACKAGES := simavr libsimavr-dev
HIL_HARNESS := target/hil/microsteer-hil

hil-deps: firmware-deps
	$(call apt_install,$(HIL_PACKAGES))

$(HIL_HARNESS): tests/hil/harness.c Makefile
	@mkdir -p $(dir $@)
	$(CC) -O2 -Wall -Wextra -Werror -I/usr/include/simavr $< -o $@ -lsimavr

# The HIL tests (tests/hil/main.rs) against the real firmware; also writes target/hil/bench.json.
hil: deps hil-deps firmware
	@$(MAKE) --no-print-directory $(HIL_HARNESS)
	HIL_HARNESS=$(CURDIR)/$(HIL_HARNESS) HIL_FIRMWARE=$(CURDIR)/$(FW_DIR)/microsteer_coils.elf \
		$(CARGO) test --locked --test hil

bench: deps
	$(CARGO) bench --locked

# Formatting and clippy with warnings as errors (the library, the CLI, every test and bench, and
# the hil test, which --all-targets leaves out as `test = false`). `make test` runs it first:
# it fails in minutes where the tests take twenty. rustfmt and clippy come with rustup's default
# profile; added when missing.
lint: deps
	@if command -v rustup >/dev/null; then \
		for c in rustfmt clippy; do rustup component list --installed | grep -q "^$$c" || rustup component add $$c; done; \
	fi
	$(CARGO) fmt --check
	$(CARGO) clippy --all-targets --locked -- -D warnings
	$(CARGO) clippy --test hil --locked -- -D warnings

fmt:
	$(CARGO) fmt

clean:
	$(CARGO) clean
