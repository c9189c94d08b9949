#!/usr/bin/env bash
# Writes the larger seeds (real recordings' messages, a 60-frame run's tables) into
# fuzz/seeds-large/<target>/, from ../shared. Not committed (tens of MB); the committed seeds in
# fuzz/seeds/ are written by the same program without --large.
#
#   bash fuzz/seed.sh
#   cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run -O mcap_source corpus/mcap_source seeds/mcap_source seeds-large/mcap_source
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build -p larc
rm -rf fuzz/seeds-large
cargo run -p larc-e2e --example fuzz_seeds -- --large fuzz/seeds-large
