#!/usr/bin/env bash
# Two builds of the render bench run one after the other, pinned to one core,
# N times, the order swapped every pair, so that each pair meets the machine
# in the same few seconds; prints each pair's medians and B/A, then the median
# of the ratios with their range. On this shared machine the two cores' speeds
# drift apart within seconds, so two builds run at once on them
# (bench/paths_side_by_side.sh) can differ by 20% in a few rounds where these
# pairs agree to a few per cent (bench/README.md).
#
#   bench/paths_in_pairs.sh PAIRS SCENE [render bench options] -- BENCH_A BENCH_B
#   bench/paths_in_pairs.sh 10 scenes/cornell-box --size 128 --spp 32 --repeats 3 -- old/paths new/paths
#
# BENCH_A and BENCH_B are `cargo bench -p render --bench paths --no-run`
# executables; `--threads` is 1 unless given (then the runs are not pinned).
set -euo pipefail
usage_end=15
source "$(dirname "$0")/two_builds.sh"
pairs=$count
pin=(taskset -c 1)
case " ${options[*]} " in
    *" --threads "*) pin=() ;;
    *) options+=(--threads 1) ;;
esac
median_of() {
    "${pin[@]}" "$1" "${options[@]}" 2>&1 | grep -o "median [0-9.]*" | cut -d' ' -f2
}
ratios=()
for i in $(seq "$pairs"); do
    if [ $((i % 2)) -eq 0 ]; then
        rate_a=$(median_of "$a")
        rate_b=$(median_of "$b")
    else
        rate_b=$(median_of "$b")
        rate_a=$(median_of "$a")
    fi
    ratio=$(awk -v a="$rate_a" -v b="$rate_b" 'BEGIN { printf "%.3f", b / a }')
    echo "pair $i: $a $rate_a, $b $rate_b M paths/s, ratio $ratio"
    ratios+=("$ratio")
done
printf '%s\n' "${ratios[@]}" | sort -n | awk '{ v[NR] = $1 } END {
    median = NR % 2 ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2
    printf "B/A: median %.3f of %d pairs, range %.3f-%.3f\n", median, NR, v[1], v[NR] }'
