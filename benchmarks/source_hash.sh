#!/usr/bin/env bash
# A short hash of the sources that a GPU call runs (src/, benchmarks/, recipes/: their .py, .sh and .toml
# files, by path and content), the same on the device's copy of the working tree and here: compare it
# with a commit's (`git stash; bash benchmarks/source_hash.sh` or in a clean checkout) to know which
# code a returned result came from.
#   bash benchmarks/source_hash.sh
set -euo pipefail
cd "$(dirname "$0")/.."
find src benchmarks recipes -type f \( -name '*.py' -o -name '*.sh' -o -name '*.toml' \) -not -path '*/__pycache__/*' \
  | LC_ALL=C sort | xargs sha1sum | sha1sum | cut -c1-12
