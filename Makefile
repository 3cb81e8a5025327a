# sppkit: `make` runs the demo on the shipped scenes, `make test` the tests.
# Every step is a file target, so an interrupted `make` resumes where it stopped.

CARGO ?= cargo
PYTHON ?= python3
TARGET_DIR ?= $(or $(CARGO_TARGET_DIR),target)
SPPKIT := $(TARGET_DIR)/release/sppkit
OUT ?= out

RUST_SOURCES := $(shell find src crates -name '*.rs') Cargo.toml Cargo.lock $(wildcard crates/*/Cargo.toml)

.DEFAULT_GOAL := demo
.PHONY: demo test bench crosscheck scenes clean

# Until the data set, training and evaluation stages exist, the demo renders
# the shipped Cornell box's camera move.
demo: $(OUT)/demo/cornell-box/complete

$(SPPKIT): $(RUST_SOURCES)
	$(CARGO) build --release --locked
	@touch $@

$(OUT)/demo/cornell-box/complete: $(SPPKIT) $(wildcard scenes/cornell-box/*)
	$(SPPKIT) render --scene scenes/cornell-box --width 256 --height 256 --spp 64 --seed 1 \
		--frames 0..24 --out $(@D) --update
	@touch $@

# The Rust tests, then the renderer against Mitsuba 3 on the Cornell box and the
# metrics against scikit-image on rendered frames (these skip with a message where
# the Python packages are missing; .ci/run installs them).
test:
	$(CARGO) test --workspace --locked
	$(PYTHON) bench/crosscheck_mitsuba.py scenes/cornell-box --size 64 --spp 1024 --variant scalar_rgb \
		--sppkit $(TARGET_DIR)/debug/sppkit --max-error 0.005 --skip-without-mitsuba
	$(PYTHON) bench/compare_ssim_skimage.py --sppkit $(TARGET_DIR)/debug/sppkit --skip-without-skimage

# Speed against Mitsuba's llvm variant (needs Mitsuba and Debian's libllvm19).
bench: $(SPPKIT)
	$(PYTHON) bench/paths_per_second.py --sppkit $(SPPKIT)

# Agreement with Mitsuba at a high sample count.
crosscheck: $(SPPKIT)
	$(PYTHON) bench/crosscheck_mitsuba.py scenes/cornell-box --size 256 --spp 1024 --sppkit $(SPPKIT)

# Regenerate the shipped classroom, atrium and courtyard (their files are committed).
scenes:
	$(CARGO) run --release --locked -p scenegen

clean:
	rm -rf $(OUT)
