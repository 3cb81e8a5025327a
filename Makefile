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

DEMO_SCENES := classroom atrium courtyard
DEMO_RENDER := --width 64 --height 64 --frames 0..8 --quiet --update
DEMO_REFERENCE_SPP := 256

# Until training exists, the demo renders the shipped Cornell box's camera
# move, and for the classroom, atrium and courtyard short sequences at 1 spp and
# at a reference spp, packed into data sets: their Table 1 (colour statistics and
# histograms) and the "no denoising" scores of 1 spp against the reference.
demo: $(OUT)/demo/cornell-box/complete $(OUT)/demo/table1/stats.md \
	$(foreach scene,$(DEMO_SCENES),$(OUT)/demo/eval/$(scene)-no-denoising.json)

$(SPPKIT): $(RUST_SOURCES)
	$(CARGO) build --release --locked
	@touch $@

.SECONDEXPANSION:

# One data set per scene and sample count; its frames stay beside it, so an
# interrupted render resumes and a changed scene re-renders what it invalidates.
$(OUT)/demo/data/%-1spp/manifest.json: $(SPPKIT) $$(wildcard scenes/$$*/*)
	$(SPPKIT) render --scene scenes/$* --spp 1 --seed 1 $(DEMO_RENDER) --out $(OUT)/demo/frames/$*-1spp --dataset $(@D)

$(OUT)/demo/data/%-reference/manifest.json: $(SPPKIT) $$(wildcard scenes/$$*/*)
	$(SPPKIT) render --scene scenes/$* --spp $(DEMO_REFERENCE_SPP) --seed 2 $(DEMO_RENDER) \
		--out $(OUT)/demo/frames/$*-reference --dataset $(@D)

DEMO_DATA := $(foreach scene,$(DEMO_SCENES),$(OUT)/demo/data/$(scene)-1spp $(OUT)/demo/data/$(scene)-reference)

$(OUT)/demo/table1/stats.md: $(SPPKIT) $(addsuffix /manifest.json,$(DEMO_DATA))
	$(SPPKIT) dataset stats $(DEMO_DATA) --out $(@D)

$(OUT)/demo/eval/%-no-denoising.json: $(SPPKIT) $(OUT)/demo/data/%-1spp/manifest.json $(OUT)/demo/data/%-reference/manifest.json
	@mkdir -p $(@D)
	$(SPPKIT) eval --input $(OUT)/demo/data/$*-1spp --target $(OUT)/demo/data/$*-reference --out $@

$(OUT)/demo/cornell-box/complete: $(SPPKIT) $(wildcard scenes/cornell-box/*)
	$(SPPKIT) render --scene scenes/cornell-box --width 256 --height 256 --spp 64 --seed 1 \
		--frames 0..24 --out $(@D) --update
	@touch $@

# The Rust tests, then the renderer against Mitsuba 3 on the Cornell box and the
# metrics against scikit-image on rendered frames (these skip with a message where
# the Python packages are missing; .ci/run installs them).
test:
	$(CARGO) test --workspace --release --locked
	$(PYTHON) bench/crosscheck_mitsuba.py scenes/cornell-box --size 64 --spp 1024 --variant scalar_rgb \
		--sppkit $(TARGET_DIR)/release/sppkit --max-error 0.005 --skip-without-mitsuba
	$(PYTHON) bench/compare_ssim_skimage.py --sppkit $(TARGET_DIR)/release/sppkit --skip-without-skimage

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
