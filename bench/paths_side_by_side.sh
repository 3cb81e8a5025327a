#!/usr/bin/env bash
# Two builds of the render bench run at the same time, one thread each on its
# own core, the cores swapped every round, so that both meet the same machine:
# on this shared machine the speed swings by 20-40% within minutes, which
# alternating runs do not cancel. Prints each build's best, median and mean
# paths/s over every repeat of every round; two copies of one build agree to
# about 1% on the mean (bench/README.md).
#
#   bench/paths_side_by_side.sh ROUNDS SCENE [render bench options] -- BENCH_A BENCH_B
#   bench/paths_side_by_side.sh 6 scenes/cornell-box --size 128 --spp 32 --repeats 5 -- old/paths new/paths
#
# BENCH_A and BENCH_B are `cargo bench -p render --bench paths --no-run`
# executables (copy each out of target/release/deps before building the next).
set -euo pipefail
usage_end=14
source "$(dirname "$0")/two_builds.sh"
rounds=$count
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
for round in $(seq "$rounds"); do
    if [ $((round % 2)) = 1 ]; then core_a=0 core_b=1; else core_a=1 core_b=0; fi
    taskset -c $core_a "$a" "${options[@]}" --threads 1 > "$work/A.out" 2>&1 &
    taskset -c $core_b "$b" "${options[@]}" --threads 1 > "$work/B.out" 2>&1 &
    wait
    for build in A B; do
        # The bench prints "N threads: r1, r2, ... M paths/s (median ...)".
        if ! grep -o "threads: [0-9., ]* M" "$work/$build.out" | tr -d 'threads:M,' | tr ' ' '\n' | grep . >> "$work/$build.rates"; then
            echo "error: build $build printed no rates:" >&2
            cat "$work/$build.out" >&2
            exit 1
        fi
    done
done
for build in A B; do
    name=$([ $build = A ] && echo "$a" || echo "$b")
    sort -n "$work/$build.rates" | awk -v name="$name" \
        '{v[NR] = $1; sum += $1} END {printf "%s: best %.3f, median %.3f, mean %.3f M paths/s, of %d\n", name, v[NR], v[int((NR + 1) / 2)], sum / NR, NR}'
done
