#!/usr/bin/env bash
# Issue 20's input and --backend auto figures, side by side in one run:
#   1. the samples CSV reader (1M two-lobe rows) and the scan's photographs decoded one at
#      a time against in parallel (48 and 150 photographs of 320x240);
#   2. fit-samples, whole process, on cpu / gpu / auto (10k and 1M samples; Ceres beside
#      it when libceres-dev is installed), and full fits of two small scans on
#      cpu / gpu / auto: wall seconds and peak memory, auto against the faster of the two.
#   scripts/inputs_auto_bench.sh            (REPEAT=2 runs each, the best kept)
# BASE=/path/to/an/older/lumifit adds its `bench inputs` line beside ours (any build that
# has `bench inputs`, e.g. commit 1a76a58, the reader before issue 20's).
# ONLY=fits runs section 2b alone (ONLY=inputs, ONLY=samples the others); NO_CERES=1
# skips Ceres.
# Needs numpy for the samples (PYTHON=..., default python3) and GNU time (/usr/bin/time).
set -euo pipefail
cd "$(dirname "$0")/.."
REPEAT=${REPEAT:-2}
PYTHON=${PYTHON:-python3}
PEERS=${PEERS:-../shared/peers}
WORK=${WORK:-$(mktemp -d)}
mkdir -p "$WORK"
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp}
[ -n "${NO_BUILD:-}" ] || cargo build --release --quiet
L=$PWD/target/release/lumifit

# Best wall seconds of REPEAT runs of a command, and the peak memory of that run:
# prints "SECONDS MIB".
best() {
  local best="" rss="" s m
  for _ in $(seq "$REPEAT"); do
    if ! /usr/bin/time -o "$WORK/time" -f "%e %M" "$@" > /dev/null 2> "$WORK/stderr"; then
      echo "failed: $*" >&2; cat "$WORK/stderr" >&2; return 1
    fi
    read -r s m < "$WORK/time"
    if [ -z "$best" ] || awk "BEGIN{exit !($s < $best)}"; then best=$s; rss=$m; fi
  done
  awk -v s="$best" -v m="$rss" 'BEGIN{printf "%.2f %.0f", s, m/1024}'
}

echo "== $(nproc) cores; lumifit $(git rev-parse --short HEAD); work in $WORK"
[ -f "$WORK/s1000000.csv" ] || "$PYTHON" "$PEERS/gen_samples.py" "$WORK/s1000000.csv" --n 1000000 --lobes 2 --noise 0.02 --seed 1 > /dev/null
for n in 10000 3000000; do
  [ -f "$WORK/s$n.csv" ] || "$PYTHON" "$PEERS/gen_samples.py" "$WORK/s$n.csv" --n "$n" --lobes 2 --noise 0.02 --seed 1 > /dev/null
done
synth() { [ -f "$WORK/$1/scan.json" ] || "$L" --quiet synth --out "$WORK/$1" "${@:2}" > /dev/null; }
synth scan16 --views 8 --width 160 --height 120 --atlas 64
synth scan48 --views 24 --width 320 --height 240 --atlas 64
synth scan150 --views 75 --width 320 --height 240 --atlas 256

if [ -z "${ONLY:-}" ] || [ "$ONLY" = inputs ]; then
echo "-- 1. inputs (best of 3)"
for bin in ${BASE:+"$BASE"} "$L"; do
  echo "   $([ "$bin" = "$L" ] && echo this build || echo "BASE $bin"):"
  "$bin" --quiet bench inputs --csv "$WORK/s1000000.csv" --scan "$WORK/scan48" | sed 's/^/     /'
  "$bin" --quiet bench inputs --scan "$WORK/scan150" | sed 's/^/     /'
done

fi

if [ -z "${ONLY:-}" ] || [ "$ONLY" = samples ]; then
echo "-- 2a. fit-samples, whole process (best of $REPEAT: wall s, peak MiB)"
for n in 10000 1000000 3000000; do
  line="   $n samples:"
  for b in cpu gpu auto; do
    r=$(best "$L" --quiet fit-samples "$WORK/s$n.csv" --lobes 2 --backend "$b" --out "$WORK/fs-$b")
    cost=$(grep -o '"final_error": *[0-9.e+-]*' "$WORK/fs-$b/report.json" | grep -o '[0-9.e+-]*$')
    line="$line  $b ${r% *} s ${r#* } MiB (cost $cost)"
    eval "t_$b=${r% *}"
  done
  echo "$line"
  awk -v a="$t_auto" -v c="$t_cpu" -v g="$t_gpu" 'BEGIN{f=(c<g)?c:g; printf "     auto / faster = %.3f\n", a/f}'
  grep -h "^backend auto" "$WORK/stderr" | sed 's/^/     /' || true
done
if [ -n "${NO_CERES:-}" ]; then
  echo "   Ceres: skipped (NO_CERES)"
elif pkg-config --exists eigen3 2>/dev/null && [ -f /usr/include/ceres/ceres.h ]; then
  [ -x "$WORK/ceres_fit" ] || g++ -O3 -march=native -o "$WORK/ceres_fit" "$PEERS/ceres_fit.cc" $(pkg-config --cflags eigen3) -lceres -lglog -lgflags -lpthread
  t=$(best "$WORK/ceres_fit" "$WORK/s1000000.csv" 2)
  echo "   Ceres, 1000000 samples: ${t% *} s ${t#* } MiB; $("$WORK/ceres_fit" "$WORK/s1000000.csv" 2 | tail -1)"
else
  echo "   Ceres: not installed (apt-get install -y libceres-dev)"
fi

fi

[ -n "${ONLY:-}" ] && [ "$ONLY" != fits ] && exit 0
echo "-- 2b. fit, whole process (best of $REPEAT: wall s, peak MiB)"
# The default fit (validated: candidates of 1, 2 and 3 lobes, then the refit) and one
# fit of one lobe (--validate 0).
for run in "scan16" "scan48" "scan48 --validate 0"; do
  set -- $run
  scan=$1; shift
  line="   $run:"
  for b in cpu gpu auto; do
    r=$(best "$L" --quiet fit "$WORK/$scan" "$@" --backend "$b" --out "$WORK/fit-$scan-$b")
    line="$line  $b ${r% *} s ${r#* } MiB"
    eval "t_$b=${r% *}"
  done
  echo "$line"
  awk -v a="$t_auto" -v c="$t_cpu" -v g="$t_gpu" 'BEGIN{f=(c<g)?c:g; printf "     auto / faster = %.3f\n", a/f}'
  grep -h "^backend auto" "$WORK/stderr" | sed 's/^/     /' || true
done
