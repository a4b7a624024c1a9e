#!/usr/bin/env bash
# Set up and run the whole test suite (unit, integration, shader validation).
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/setup.sh
cargo test "$@"
