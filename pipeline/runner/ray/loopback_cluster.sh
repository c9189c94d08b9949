#!/usr/bin/env bash
# A Ray cluster of two nodes on this machine, on loopback only, for trying the Ray engine and for
# its benchmarks: runs COMMAND with LARC_RAY_ADDRESS set to the head, then stops the cluster.
#
#   sudo LARC_RAY_VENV=~/.cache/larc/ray-2.61.0 bash pipeline/ray/loopback_cluster.sh \
#       sh -c 'larc run examples/gardens_point.toml --out runs/gp --engine ray --address "$LARC_RAY_ADDRESS"'
#
# Ray binds every interface and advertises the machine's address; inside a network namespace of
# its own (root: unshare -n) it can use 127.0.0.1 only, and in a PID namespace of its own every
# Ray process ends with the command. Each node gets NODE_CPUS CPUs (default 1); a fresh token
# authenticates the processes of the cluster.
set -euo pipefail
if [ "${1:-}" != "--inside" ]; then
    exec unshare -n -p -f --mount-proc bash "$0" --inside "$@"
fi
shift
ip link set lo up
VENV="${LARC_RAY_VENV:-$HOME/.cache/larc/ray-2.61.0}"
T="$(mktemp -d /tmp/lrc.XXXXXX)"   # short: Ray's sockets live under it
trap '"$VENV/bin/ray" stop --force >/dev/null 2>&1 || true; rm -rf "$T"' EXIT
(umask 077; "$VENV/bin/python" -c "import secrets; print(secrets.token_hex(32))" > "$T/token")
export RAY_AUTH_TOKEN_PATH="$T/token" RAY_USAGE_STATS_ENABLED=0
common=(--node-ip-address=127.0.0.1 --disable-usage-stats --num-cpus="${NODE_CPUS:-1}" --include-log-monitor=false)
"$VENV/bin/ray" start --head --port=6390 --include-dashboard=false --temp-dir="$T/h" "${common[@]}" > "$T/head.log" 2>&1
"$VENV/bin/ray" start --address=127.0.0.1:6390 --temp-dir="$T/n" "${common[@]}" > "$T/node2.log" 2>&1
export LARC_RAY_ADDRESS=127.0.0.1:6390 LARC_RAY_PYTHON="$VENV/bin/python"
"$@"
