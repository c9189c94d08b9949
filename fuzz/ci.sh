#!/usr/bin/env bash
# CI: build larc's fuzz targets and run each for 60 s (FUZZ_SECONDS) on its committed seeds.
# A crash, a hang (> 10 s on one input) or an allocation over the target's bound fails the
# script; the input is left in fuzz/artifacts/<target>/.
#
#   bash fuzz/ci.sh                 # every target, 60 s each
#   FUZZ_SECONDS=10 bash fuzz/ci.sh mcap_source pixels
#
# The machine has a stable toolchain only: cargo fuzz's nightly flags (-Zsanitizer=address)
# are accepted with RUSTC_BOOTSTRAP=1.
set -euo pipefail
cd "$(dirname "$0")"
export RUSTC_BOOTSTRAP=1

if ! cargo fuzz --version >/dev/null 2>&1; then
    cargo install cargo-fuzz --locked
fi

seconds="${FUZZ_SECONDS:-60}"
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
    targets=(mcap_source cdr_image foxglove_image pixels parquet_tables pipeline_file)
fi

# Per-target allocation bound in MB (libFuzzer's -malloc_limit_mb); see README.md.
limit() {
    case "$1" in
        parquet_tables) echo 2100 ;;
        pixels) echo 600 ;;
        *) echo 512 ;;
    esac
}

# A brief run does not need the long runs' full optimisation: CI builds at opt-level 1 in its
# own target folder (9 min instead of 10 cold on 2 cores; the bounds and oracles are the same).
export CARGO_PROFILE_RELEASE_OPT_LEVEL="${CARGO_PROFILE_RELEASE_OPT_LEVEL:-1}"
target_dir="${FUZZ_TARGET_DIR:-target/ci}"

cargo fuzz build -O --target-dir "$target_dir"
for t in "${targets[@]}"; do
    work="$(mktemp -d)"
    echo "== $t: ${seconds} s"
    cargo fuzz run -O --target-dir "$target_dir" "$t" "$work" "seeds/$t" -- \
        -max_total_time="$seconds" -rss_limit_mb=2048 -malloc_limit_mb="$(limit "$t")" \
        -timeout=10 -print_final_stats=1 2>&1 | grep -E "^(stat::number_of_executed_units|SUMMARY|==[0-9]+== ERROR)|Done [0-9]+ runs" || true
    status="${PIPESTATUS[0]}"
    rm -rf "$work"
    if [ "$status" -ne 0 ]; then
        echo "$t: libFuzzer failed (exit $status); the input is in fuzz/artifacts/$t/" >&2
        exit 1
    fi
done
echo "fuzz: every target ran ${seconds} s without a finding"
