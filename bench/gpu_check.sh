#!/usr/bin/env bash
# The GPU measurements, in one run on a GPU machine that has no
# network: the training step at the study's batch in f32 and f16, one
# 1024x1024 inference frame, and 200 training steps of the quick profile's
# L_HDR model on real renders, with the GPU's memory sampled throughout.
#
# Build here (the machine with the registries), then carry bench/gpu-bin/:
#   bench/gpu_check.sh build
# On the GPU machine, from the repository root:
#   bench/gpu_check.sh run [OUT_DIR]
# SMOKE=1 shrinks every size, to check the script on lavapipe.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=bench/gpu-bin

if [ "${1:-}" = build ]; then
    export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$HOME/.cache/sppkit-wgpu-target}"
    cargo build --release --locked --features wgpu
    bench=$(cargo bench --locked -p denoise --features wgpu --bench step --no-run --message-format=json 2>/dev/null |
        python3 -c 'import json, sys
for line in sys.stdin:
    m = json.loads(line)
    if m.get("reason") == "compiler-artifact" and m["target"]["name"] == "step" and m.get("executable"):
        print(m["executable"])')
    mkdir -p "$BIN"
    cp "$CARGO_TARGET_DIR/release/sppkit" "$BIN/sppkit"
    cp "$bench" "$BIN/step"
    ls -la "$BIN"
    exit 0
fi

[ "${1:-}" = run ] || { echo "usage: bench/gpu_check.sh build | run [OUT_DIR]" >&2; exit 2; }
OUT=${2:-${OUT:-/tmp/gpu-check}}
mkdir -p "$OUT"
SPPKIT=$BIN/sppkit
if [ "${SMOKE:-0}" = 1 ]; then
    SIZE=64 FRAMES=8 VALIDATION=2 REFERENCE_SPP=8 STEPS_FRAME=64 CROP=32 EPOCHS=1 BATCHES=2 BENCH_STEPS=1
else
    SIZE=128 FRAMES=32 VALIDATION=16 REFERENCE_SPP=256 STEPS_FRAME=1024 CROP=128 EPOCHS=50 BATCHES=4 BENCH_STEPS=5
fi

{
    date -u
    nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>&1 || echo "no nvidia-smi"
    command -v vulkaninfo >/dev/null && vulkaninfo --summary 2>&1 | grep -E 'deviceName|apiVersion|driverName' || true
} | tee "$OUT/machine.txt"

# The GPU's memory, once a second, for the peaks.
if command -v nvidia-smi >/dev/null; then
    nvidia-smi --query-gpu=timestamp,memory.used,utilization.gpu --format=csv -l 1 > "$OUT/gpu-memory.csv" &
    SAMPLER=$!
    trap 'kill $SAMPLER 2>/dev/null || true' EXIT
fi

stage() { echo "== $1 ($(date -u +%T))" | tee -a "$OUT/log.txt"; }

for precision in f32 f16; do
    stage "step benchmark, wgpu, $precision"
    "$BIN/step" --device wgpu --precision "$precision" --steps "$BENCH_STEPS" --frame "$STEPS_FRAME" --crop "$CROP" 2>&1 |
        grep -v XDG_RUNTIME_DIR | tee "$OUT/step-$precision.txt"
done

# The quick profile's courtyard data at its scale: two 1 spp copies, guides,
# and the validation path at 1 spp and at the reference spp.
CPUS=$(nproc)
render() {
    "$SPPKIT" render --quiet --update --scene scenes/courtyard --width "$SIZE" --height "$SIZE" --threads "$CPUS" "$@"
}
stage "renders"
D=$OUT/data
render --spp 1 --seed 3 --frames "0..$FRAMES" --out "$D/frames-a"
render --spp 1 --seed 4 --frames "0..$FRAMES" --out "$D/frames-b"
render --spp 64 --seed 7 --frames "0..$FRAMES" --aovs-only --out "$D/frames-guides"
render --camera scenes/courtyard/camera-validation.toml --spp 1 --seed 6 --frames "0..$VALIDATION" --out "$D/frames-val"
render --camera scenes/courtyard/camera-validation.toml --spp "$REFERENCE_SPP" --seed 1006 --frames "0..$VALIDATION" --out "$D/frames-val-ref"
for name in a b; do
    "$SPPKIT" dataset build --quiet --frames "$D/frames-$name" --guides "$D/frames-guides" --out "$D/$name"
done
"$SPPKIT" dataset build --quiet --frames "$D/frames-val" --guides "$D/frames-val-ref" --out "$D/val"
"$SPPKIT" dataset build --quiet --frames "$D/frames-val-ref" --out "$D/val-ref"

for precision in f32 f16; do
    stage "training, $((EPOCHS * BATCHES)) steps, wgpu, $precision"
    config=$OUT/lhdr-1spp-$precision.toml
    cat > "$config" <<EOF
seed = 1
loss = "hdr"
epochs = $EPOCHS
batches_per_epoch = $BATCHES

[schedule]
learning_rate = 0.0003
ramp_up = true
ramp_up_epochs = $(python3 -c "print(10 * $EPOCHS / 300)")

[network]
precision = "$precision"

[batch]
crop = $([ "${SMOKE:-0}" = 1 ] && echo 32 || echo 64)
frames = 7
size = 4

[validation]
input = "$D/val"
target = "$D/val-ref"

[[pairs]]
input = "$D/a"
target = "$D/b"
target_kind = "noisy"
EOF
    { time "$SPPKIT" train --quiet --device wgpu --config "$config" --out "$OUT/model-$precision"; } 2>&1 |
        grep -v XDG_RUNTIME_DIR | tee "$OUT/train-$precision.txt"
done
stage "done"
echo "Figures: $OUT/step-*.txt, $OUT/train-*.txt (and $OUT/model-*/curves.csv), $OUT/gpu-memory.csv"
