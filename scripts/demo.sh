#!/usr/bin/env bash
# Set up, build, and run `lumifit demo` (extra arguments are passed on, e.g. --out DIR).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh
cargo run --release --quiet -- demo "$@"
