# sppkit: `make` runs the demo on the shipped scenes, `make test` the tests.
# Every step is a file target, so an interrupted `make` resumes where it stopped,
# and `make -j` runs independent renders and trainings side by side.

CARGO ?= cargo
PYTHON ?= python3
TARGET_DIR ?= $(or $(CARGO_TARGET_DIR),target)
# `make`'s binary: Cargo.toml's dist profile (link-time optimised), built for
# the processor generation CPU: x86-64-v3 (AVX2, FMA, BMI2; x86 processors
# since 2013-2015) where the building machine has every feature of it, rustc's
# default otherwise. `make CPU=x86-64` builds for any x86-64 machine (delete
# the binary after changing CPU); `make BUILD=release` uses the tests' release
# build instead, so that `make` and `make test` build burn once. Every choice
# renders the same bits (bench/README.md).
BUILD ?= dist
CPU ?= $(shell rustc --print cfg | grep -qx 'target_arch="x86_64"' && \
	! rustc --print cfg -C target-cpu=x86-64-v3 | grep '^target_feature=' | \
	grep -qvxF "$$(rustc --print cfg -C target-cpu=native)" && echo x86-64-v3)
SPPKIT := $(TARGET_DIR)/$(BUILD)/sppkit
# Where the pipeline's generated rules go; the pipeline's own files go where
# its TOML's `out` key says (out/PROFILE for the shipped ones).
OUT ?= out

RUST_SOURCES := $(shell find src crates -name '*.rs') Cargo.toml Cargo.lock $(wildcard crates/*/Cargo.toml)

.DEFAULT_GOAL := reproduce
.PHONY: reproduce demo install test docs-check measurements bench bench-rays crosscheck scenes clean

# The study's pipeline at one scale: pipelines/$(PROFILE).toml (demo, quick or
# paper). `make` runs the demo; `make PROFILE=quick reproduce` the quick one.
PROFILE ?= demo
PIPELINE := pipelines/$(PROFILE).toml
PIPELINE_MK := $(OUT)/$(PROFILE)/pipeline.mk

reproduce: $(OUT)/$(PROFILE)/report/report.md
demo:
	$(MAKE) PROFILE=demo reproduce

# The RUSTFLAGS of `make`'s binary.
BUILD_FLAGS = $(if $(filter dist,$(BUILD)),RUSTFLAGS="$(strip $(RUSTFLAGS) $(if $(CPU),-C target-cpu=$(CPU)))")

$(SPPKIT): $(RUST_SOURCES)
	$(BUILD_FLAGS) $(CARGO) build --profile $(BUILD) --locked
	@touch $@

# The pipeline's rules (one per render, data set, model, evaluation and the
# report) are generated from its TOML, and regenerated when it changes.
ifeq ($(filter install test docs-check measurements clean bench bench-rays crosscheck scenes,$(MAKECMDGOALS)),)
include $(PIPELINE_MK)
endif

$(PIPELINE_MK): $(PIPELINE) $(SPPKIT)
	$(SPPKIT) pipeline makefile --pipeline $(PIPELINE) --out $@

# `make install` puts `make`'s binary on the PATH as $(PREFIX)/bin/sppkit; it
# carries its base model, so it runs from any folder.
PREFIX ?= $(HOME)/.local
install: $(SPPKIT)
	install -D -m 755 $(SPPKIT) $(DESTDIR)$(PREFIX)/bin/sppkit

# Issue numbers and accounts of earlier work appear only in CHANGELOG.md, and
# their links resolve.
docs-check:
	$(PYTHON) bench/check_docs.py

# The AVX-512 lockstep's bits on a processor with AVX-512: this one, or an
# emulated one (bench/avx512_emulated.py), in the build of the given profile.
AVX512_LOCKSTEP_TEST = $(PYTHON) bench/avx512_emulated.py test render lockstep --with scenes/cornell-box \
	--env SPPKIT_LOCKSTEPS=avx512x16

# The formatting and lint checks; the tests that kill a command mid-write,
# in the build with fault injection (no other build has it, and the normal
# test run after it relinks the binary without); the Rust tests; the AVX-512
# lockstep's bits in the release build and in make's own; then the renderer against Mitsuba 3 on the Cornell box (as it
# is, and with blocks of GGX metal at alpha 0.1 and 0.5), and the
# metrics against scikit-image on rendered frames, the glTF loader against
# trimesh's OBJ of the same scene (these skip with a message where the Python
# packages are missing; .ci/run installs them), and every command of the
# README's and the guide's code blocks at small sizes, and the Python
# package against the command line (built into a scratch folder); after the documents'
# check, a static check that the bench scripts' imports from one another
# resolve, and the speed bench's reading of its paired ratios (its doctests).
test: docs-check
	$(PYTHON) bench/check_local_imports.py
	$(PYTHON) -m doctest bench/paths_per_second.py
	$(CARGO) fmt --all --check
	$(CARGO) clippy --workspace --all-targets --release --locked -- -D warnings
	$(CARGO) test --release --locked --features fault-injection --test cli -- killed_at_any_step
	$(CARGO) test --workspace --release --locked
	$(AVX512_LOCKSTEP_TEST) --profile release
	$(if $(filter dist,$(BUILD)),$(BUILD_FLAGS) $(AVX512_LOCKSTEP_TEST) --profile dist)
	$(PYTHON) bench/crosscheck_mitsuba.py scenes/cornell-box --size 64 --spp 1024 --variant scalar_rgb \
		--sppkit $(TARGET_DIR)/release/sppkit --max-error 0.005 --skip-without-mitsuba
	for roughness in 0.316 0.707; do \
		$(PYTHON) bench/crosscheck_mitsuba.py scenes/cornell-box --metal-blocks $$roughness --size 64 --spp 1024 \
			--variant scalar_rgb --sppkit $(TARGET_DIR)/release/sppkit --max-error 0.005 --skip-without-mitsuba || exit 1; \
	done
	$(PYTHON) bench/compare_ssim_skimage.py --sppkit $(TARGET_DIR)/release/sppkit --skip-without-skimage
	$(PYTHON) bench/crosscheck_gltf_obj.py --size 64 --spp 64 --sppkit $(TARGET_DIR)/release/sppkit --max-error 0.005 \
		--skip-if-missing
	$(PYTHON) bench/test_python_package.py --sppkit $(TARGET_DIR)/release/sppkit --site $(TARGET_DIR)/python-site
	$(PYTHON) bench/check_doc_commands.py --sppkit $(TARGET_DIR)/release/sppkit --python-package $(TARGET_DIR)/python-site

# The benchmarks of bench/measure.py into bench/measurements/DATE-COMMIT/, then
# docs/measurements.md from every such folder. Run it with nothing else on the
# cores; `bench/measure.py run --only NAME` runs one (slow ones: build,
# specialize-courtyard).
measurements: $(SPPKIT)
	$(PYTHON) bench/measure.py run --sppkit $(SPPKIT) --build $(BUILD)
	$(PYTHON) bench/measure.py page

# Speed against Mitsuba's llvm variant (needs Mitsuba and Debian's libllvm19).
bench: $(SPPKIT)
	$(PYTHON) bench/paths_per_second.py --sppkit $(SPPKIT)

# Traversal alone against Embree, on the same rays; sppkit's rays bench is
# built as `make`'s binary is, and Embree is timed through Mitsuba and
# through its own single-ray calls at two build qualities.
bench-rays:
	$(BUILD_FLAGS) $(PYTHON) bench/trace_rays.py --profile $(BUILD)
	$(BUILD_FLAGS) $(PYTHON) bench/embree_build_quality.py --profile $(BUILD)

# Agreement with Mitsuba at a high sample count.
crosscheck: $(SPPKIT)
	$(PYTHON) bench/crosscheck_mitsuba.py scenes/cornell-box --size 256 --spp 1024 --sppkit $(SPPKIT)

# Regenerate the shipped classroom, atrium and courtyard (their files are committed).
scenes:
	$(CARGO) run --release --locked -p scenegen

clean:
	rm -rf $(OUT)
