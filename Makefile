# microsteer: `make run` starts microsteer on the digital twin; `make test` runs every test.
# Both install what a fresh Debian machine lacks (system packages via apt-get, with sudo when
# not root), so nothing needs installing by hand.

SHELL := /bin/bash
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

# Build: OpenCV and the libclang its bindings are generated with; libudev for serial ports.
SYSTEM_PACKAGES := libopencv-dev clang libclang-dev pkg-config libudev-dev
# Tests only.
TEST_PACKAGES :=

CARGO ?= cargo

.PHONY: all run test deps test-deps build bench lint fmt clean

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

build: deps
	$(CARGO) build --release --locked

run: build
	./target/release/microsteer serve

test: test-deps
	$(CARGO) test --locked

bench: deps
	$(CARGO) bench --locked

lint:
	$(CARGO) fmt --check
	$(CARGO) clippy --all-targets --locked -- -D warnings

fmt:
	$(CARGO) fmt

clean:
	$(CARGO) clean
