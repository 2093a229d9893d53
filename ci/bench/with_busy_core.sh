#!/usr/bin/env bash
# Runs a command while a busy loop occupies the machine's last CPU (taskset), as another job or
# a compile would: how the engine's threads cope when one of them loses its core now and then.
#   usage: ci/bench/with_busy_core.sh COMMAND [ARGS...]
#   e.g.   ci/bench/with_busy_core.sh ci/bench/pair.sh target/release/study /tmp/study-old 6500 2 4 1500
set -euo pipefail
cpu=$(( $(nproc) - 1 ))
taskset -c "$cpu" sh -c 'while :; do :; done' &
loop=$!
trap 'kill "$loop" 2>/dev/null || true' EXIT
"$@"
