#!/usr/bin/env bash
# Instructions per steady-state step of the N = 6500 bench heap (callgrind; repeatable whatever
# the host does): the difference of a 41-step and a 21-step run, over 20.
#   usage: ci/bench/instructions.sh [BINARY=target/release/study]
set -euo pipefail
b=${1:-target/release/study}
count() {
  valgrind --tool=callgrind --callgrind-out-file=/dev/null \
    --toggle-collect='sandpile::engine::Simulation::step' \
    "$b" bench --particles 6500 --steps "$1" --threads 1 \
    --cache-dir "${BENCH_CACHE:-target/release/bench-cache}" 2>&1 |
    sed 's/,//g' | awk '/refs/ {print $4}'
}
i21=$(count 20); i41=$(count 40)
echo "$b: $(( (i41 - i21) / 20 )) instructions per step"
