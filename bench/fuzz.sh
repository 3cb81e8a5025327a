#!/usr/bin/env bash
# Runs every fuzz target for SECONDS each (default 600), its corpus seeded from
# the shipped scenes and from a frame and data set rendered here, and prints
# each target's executions. A crash stops the run and leaves its input under
# fuzz/artifacts/TARGET/. Needs cargo-fuzz (`cargo install cargo-fuzz`); runs
# on stable Rust without a sanitizer (`-s none`). A single allocation may
# reach 64 GiB (what a header may declare on a large machine; sppkit bounds it
# by the memory available), resident memory 4 GiB. FUZZ_SEED fixes libFuzzer's
# seed (0: a new one each run); FUZZ_RUNS, if set, runs each target that many
# inputs instead of SECONDS, so that a run is the same on every machine.
#   bench/fuzz.sh [SECONDS] [TARGET...]
set -euo pipefail
cd "$(dirname "$0")/.."
seconds=${1:-600}
shift || true
targets=("${@:-obj gltf camera_toml scene_toml exr_frame npy manifest train_config}")
# shellcheck disable=SC2206
targets=(${targets[*]})
corpus=${FUZZ_CORPUS:-$HOME/.cache/sppkit-fuzz-corpus}
# The sppkit that renders the seed frame: $SPPKIT, or the release build of the
# target folder `make` uses.
sppkit=${SPPKIT:-${CARGO_TARGET_DIR:-target}/release/sppkit}
export CARGO_TARGET_DIR=${FUZZ_TARGET_DIR:-$HOME/.cache/sppkit-fuzz-target}

seed() {
    local target=$1
    shift
    mkdir -p "$corpus/$target"
    for file in "$@"; do
        [ -f "$file" ] && cp "$file" "$corpus/$target/$(echo "$file" | tr '/' '_')"
    done
    return 0
}

samples=$(mktemp -d)
trap 'rm -rf "$samples"' EXIT
"$sppkit" render --quiet --scene scenes/cornell-box --width 8 --height 6 --spp 1 --seed 1 --frames 0..2 \
    --out "$samples/frames" --dataset "$samples/data"

seed obj scenes/cornell-box/cornell-box.obj scenes/cornell-box/cornell-box.mtl
seed gltf scenes/*/*.gltf $(find ../shared/scenes-ext -name '*.glb' -size -2M 2>/dev/null)
seed camera_toml scenes/*/camera*.toml
seed scene_toml scenes/*/scene.toml
seed exr_frame "$samples"/frames/frame_0000*.exr
seed npy "$samples"/data/*.npy
seed manifest "$samples/data/manifest.json"
seed train_config results/*/configs/*.toml

cd fuzz
for target in "${targets[@]}"; do
    log=$(mktemp)
    budget=(-max_total_time="$seconds")
    [ -n "${FUZZ_RUNS:-}" ] && budget=(-runs="$FUZZ_RUNS")
    cargo fuzz run -s none -O "$target" "$corpus/$target" -- \
        "${budget[@]}" -rss_limit_mb=4096 -malloc_limit_mb=65536 -max_len=65536 \
        -seed="${FUZZ_SEED:-0}" -print_final_stats=1 >"$log" 2>&1 ||
        {
            grep -E 'panicked at|ERROR: libFuzzer|at .*/(crates|fuzz)/' "$log" | head -20
            echo "$target: crashed; the input is under fuzz/artifacts/$target/"
            exit 1
        }
    runs=$(grep -o 'stat::number_of_executed_units: *[0-9]*' "$log" | grep -o '[0-9]*$')
    echo "$target: $runs executions, no crash"
    rm -f "$log"
done
