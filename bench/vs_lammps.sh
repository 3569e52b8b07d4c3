#!/bin/sh
# vs_lammps.sh SIZE: LAMMPS (Debian's lammps package, binary lmp) and ibm_dem.h
# on the same granular scene (../shared/bench-lammps: confined, 1000 steps),
# one after the other in one go, and prints "ratio: X" = LAMMPS loop time /
# ours. SIZE is 10k (default), 100k or 1M. Writes only under a temp dir.
# Skips (exit 0, says why) when lmp, python3 or the shared scene is missing.
# Env: LMP (default lmp), SHARED (default <repo>/../shared/bench-lammps),
#      CC (default cc), CFLAGS (default -O2), RUNS (ours, best of; default 3).
set -eu
here=$(cd "$(dirname "$0")" && pwd)
root=$(dirname "$here")
SIZE=${1:-10k}
LMP=${LMP:-lmp}
SHARED=${SHARED:-$root/../shared/bench-lammps}
CC=${CC:-cc}
CFLAGS=${CFLAGS:--O2}
RUNS=${RUNS:-3}
case $SIZE in
  10k)  dims="40 25 10" ;;
  100k) dims="100 100 10" ;;
  1M)   dims="400 250 10" ;;
  *) echo "usage: $0 [10k|100k|1M]" >&2; exit 2 ;;
esac
if ! command -v "$LMP" >/dev/null 2>&1; then
  echo "vs_lammps: skipped: LAMMPS ($LMP) is not installed (Debian: apt-get install lammps)"; exit 0
fi
if [ ! -f "$SHARED/in.granbench" ] || [ ! -f "$SHARED/gen_data.py" ]; then
  echo "vs_lammps: skipped: the shared LAMMPS scene is not at $SHARED (in.granbench, gen_data.py)"; exit 0
fi
if ! command -v python3 >/dev/null 2>&1; then
  echo "vs_lammps: skipped: python3 (for gen_data.py) is not installed"; exit 0
fi
tmp=$(mktemp -d "${TMPDIR:-/tmp}/vs_lammps.XXXXXX")
trap 'rm -rf "$tmp"' EXIT INT TERM
# ours, built here (not in the repository's build/)
$CC -std=c99 $CFLAGS -ffp-contract=off -I"$root" "$root/bench/bench_dem.c" -o "$tmp/bench_dem" -lm
python3 "$SHARED/gen_data.py" $dims "$tmp/scene.data"
echo "vs_lammps: $SIZE confined, 1000 steps, 1 core; LAMMPS once, ours best of $RUNS"
OMP_NUM_THREADS=1 "$LMP" -nocite -screen none -log "$tmp/lammps.log" -in "$SHARED/in.granbench" \
  -var data "$tmp/scene.data" -var ztop 8.65 -var steps 1000 >/dev/null
lt=$(awk '/^Loop time of/ && $9 == 1000 { print $4; exit }' "$tmp/lammps.log")
ke=$(awk '$1 == 100 && NF == 4 { print $3; exit }' "$tmp/lammps.log")
out=$("$tmp/bench_dem" --loop-time -r "$RUNS" "$SIZE")
ours=$(echo "$out" | awk '/^ibm loop time:/ { print $4 }')
echo "lammps: loop time $lt s ($(awk -v t="$lt" -v s="$SIZE" 'BEGIN { n = s == "10k" ? 1e4 : s == "100k" ? 1e5 : 1e6; printf "%.1f", t / n / 1000 * 1e9 }') ns/particle-step), KE/particle at step 100: $ke"
echo "ibm:    loop time $ours s ($(awk -v t="$ours" -v s="$SIZE" 'BEGIN { n = s == "10k" ? 1e4 : s == "100k" ? 1e5 : 1e6; printf "%.1f", t / n / 1000 * 1e9 }') ns/particle-step), flags: -std=c99 $CFLAGS -ffp-contract=off"
awk -v a="$lt" -v b="$ours" 'BEGIN { printf "ratio: %.2f\n", a / b }'
