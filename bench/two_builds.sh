# Sourced by the scripts that compare two render-bench builds: reads
# `COUNT SCENE [options] -- BENCH_A BENCH_B` into $count, the options array
# and $a and $b, or prints the calling script's usage (its header lines
# 2..$usage_end) and exits.
if [ $# -lt 4 ]; then
    sed -n "2,${usage_end}p" "$0" >&2
    exit 2
fi
count=$1
shift
options=()
while [ $# -gt 0 ] && [ "$1" != "--" ]; do
    options+=("$1")
    shift
done
[ $# -eq 3 ] || { echo "error: give two bench executables after --" >&2; exit 2; }
a=$2
b=$3
