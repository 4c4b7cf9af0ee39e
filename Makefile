# microsteer: `make run` starts microsteer on the digital twin; `make test` runs every test.
# Both install what a fresh Debian machine lacks (system packages via apt-get, with sudo when
# not root), so nothing needs installing by hand.

SHELL := /bin/bash
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

# Build: OpenCV and the libclang its bindings are generated with; libudev for serial ports.
SYSTEM_PACKAGES := libopencv-dev clang libclang-dev pkg-config libudev-dev
# Tests only: Debian's chromium for the browser tests (driven by playwright-core from npm).
TEST_PACKAGES := chromium

CARGO ?= cargo

.PHONY: all run test deps test-deps node-deps web-deps build e2e bench lint fmt clean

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

build: deps
	$(CARGO) build --release --locked

run: build web-deps
	./target/release/microsteer serve

test: test-deps web-deps
	$(CARGO) test --locked
	$(MAKE) --no-print-directory e2e

# Browser tests only: screenshots and fps.json go to target/e2e/.
e2e: test-deps web-deps
	$(CARGO) build --locked
	node --test --test-concurrency=1 --test-timeout=600000 $(E2E_TESTS)

bench: deps
	$(CARGO) bench --locked

lint:
	$(CARGO) fmt --check
	$(CARGO) clippy --all-targets --locked -- -D warnings

fmt:
	$(CARGO) fmt

clean:
	$(CARGO) clean
