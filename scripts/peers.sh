#!/usr/bin/env bash
# lumifit fit-samples side by side with the peers (Ceres Solver, SciPy MINPACK) on the
# same generated samples: 1M two-lobe samples with 2% noise by default.
#   scripts/peers.sh [N] [LOBES] [NOISE]
# Needs the peers' tools (../shared/peers/README.md): numpy and scipy, libceres-dev.
set -euo pipefail
cd "$(dirname "$0")/.."
N=${1:-1000000}
LOBES=${2:-2}
NOISE=${3:-0.02}
PEERS=${PEERS:-../shared/peers}
WORK=${WORK:-$(mktemp -d)}
mkdir -p "$WORK"
export XDG_RUNTIME_DIR=${XDG_RUNTIME_DIR:-/tmp}

cargo build --release --quiet
python3 "$PEERS/gen_samples.py" "$WORK/samples.csv" --n "$N" --lobes "$LOBES" --noise "$NOISE" --seed 1 > "$WORK/truth.json"
g++ -O3 -march=native -o "$WORK/ceres_fit" "$PEERS/ceres_fit.cc" $(pkg-config --cflags eigen3) -lceres -lglog -lgflags -lpthread

echo "== $N samples, $LOBES lobes, noise $NOISE ($(nproc) cores)"
for backend in cpu gpu; do
  echo "-- lumifit --backend $backend"
  ./target/release/lumifit --quiet fit-samples "$WORK/samples.csv" --lobes "$LOBES" --backend "$backend" --out "$WORK/lumifit-$backend" | tail -1
done
echo "-- Ceres"
"$WORK/ceres_fit" "$WORK/samples.csv" "$LOBES" | tail -1
echo "-- SciPy"
python3 "$PEERS/scipy_fit.py" "$WORK/samples.csv" --lobes "$LOBES" | tail -1
