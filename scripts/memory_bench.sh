#!/usr/bin/env bash
# Issue 20's bounded-memory figure: the big scan (150 photographs of 320x240, 1024² atlas,
# about 1M texels and 30M samples) fitted on each backend, with wall seconds, peak resident
# memory (GNU time's maximum RSS) and the resident memory sampled every second against the
# fit's progress (which stage holds the peak).
#   scripts/memory_bench.sh                 (BACKENDS="cpu gpu", FIT_ARGS="--validate 0")
# WORK=dir keeps the scan and the logs; ATLAS=, VIEWS=, WIDTH=, HEIGHT= resize the scan;
# LUMIFIT=path measures another build (e.g. a copy of an older one); NICE=10 runs
# everything under nice; NO_BUILD=1 skips cargo build; LIMIT_MIB=12000 stops
# a fit that grows past it.
set -euo pipefail
cd "$(dirname "$0")/.."
WORK=${WORK:-$(mktemp -d)}
ATLAS=${ATLAS:-1024}; VIEWS=${VIEWS:-75}; WIDTH=${WIDTH:-320}; HEIGHT=${HEIGHT:-240}
BACKENDS=${BACKENDS:-cpu gpu}
FIT_ARGS=${FIT_ARGS:---validate 0}
# A fit that passes this resident size (MiB) is stopped.
LIMIT_MIB=${LIMIT_MIB:-12000}
N="nice -n ${NICE:-10}"
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp}
mkdir -p "$WORK"
[ -n "${NO_BUILD:-}" ] || $N cargo build --release --quiet
L=${LUMIFIT:-$PWD/target/release/lumifit}
SCAN=$WORK/scan_${VIEWS}v_${WIDTH}x${HEIGHT}_${ATLAS}
[ -f "$SCAN/scan.json" ] || $N "$L" synth --quiet --views "$VIEWS" --width "$WIDTH" \
  --height "$HEIGHT" --atlas "$ATLAS" --out "$SCAN" > /dev/null
echo "== $(nproc) cores; $L ($(git rev-parse --short HEAD)$(git diff --quiet || echo +dirty) checked out); scan $SCAN; fit $FIT_ARGS"
for b in $BACKENDS; do
  out=$WORK/fit_$b
  log=$WORK/rss_$b.log
  rm -rf "$out"
  # shellcheck disable=SC2086
  /usr/bin/time -o "$WORK/time_$b" -f "%e %M" $N "$L" fit "$SCAN/scan.json" --out "$out" \
    --backend "$b" $FIT_ARGS > "$WORK/stdout_$b" 2> "$WORK/stderr_$b" &
  tpid=$!
  : > "$log"
  t0=$(date +%s.%N)
  # The fit is time's child; sample its resident memory until it ends.
  while kill -0 "$tpid" 2> /dev/null; do
    fpid=$(pgrep -P "$tpid" | head -1 || true)
    if [ -n "$fpid" ] && [ -r "/proc/$fpid/status" ]; then
      rss=$(awk '/^VmRSS:/{print int($2/1024)}' "/proc/$fpid/status" 2> /dev/null || true)
      [ -n "$rss" ] && echo "$(date +%s.%N) $rss" >> "$log"
      if [ -n "$rss" ] && [ "$rss" -gt "$LIMIT_MIB" ]; then
        echo "fit on $b passed LIMIT_MIB=$LIMIT_MIB: stopped" >&2; kill "$fpid"
      fi
    fi
    sleep 0.5
  done
  if ! wait "$tpid"; then echo "fit on $b failed:" >&2; tail -5 "$WORK/stderr_$b" >&2; continue; fi
  read -r s m < "$WORK/time_$b"
  # The stages' seconds from report.json laid end to end from the start (process start-up
  # is in load), and the largest resident memory sampled in each.
  python3 - "$out/report.json" "$log" "$t0" "$b" "$s" "$m" <<'PY'
import json, sys
report, log, t0, b, wall, peak = sys.argv[1:]
r = json.load(open(report))
rows = [tuple(map(float, l.split())) for l in open(log) if l.strip()]
def find(o, key):
    if isinstance(o, dict):
        if key in o and isinstance(o[key], (int, float)):
            return o[key]
        for v in o.values():
            x = find(v, key)
            if x is not None:
                return x
    return None
print(f"{b:4} wall {float(wall):7.1f} s  peak {float(peak)/1024:6.0f} MiB  "
      f"({find(r, 'texels_covered')} texels, {find(r, 'samples')} samples)")
at = float(t0)
for name, sec in r["seconds"].items():
    if not isinstance(sec, (int, float)) or name == "total":
        continue
    inside = [m for (t, m) in rows if at <= t < at + sec]
    print(f"     {name:28} {sec:7.1f} s  max {max(inside) if inside else float('nan'):6.0f} MiB")
    at += sec
PY
done
