#!/usr/bin/env bash
# Waits until the host is calm, then runs a command: every INTERVAL seconds (default 150) one
# thread times 1000 steps of the N = 6500 bench heap, and once two probes in a row reach
# THRESHOLD particle-steps/s the command runs (then this script exits with its status). The
# development VM's host is shared and its speed changes within minutes; the README's tables are
# measured on a calm host (one thread at N = 6500 about 5e6 on the Zen 3 EPYC of 2026-12-18).
#   usage: [INTERVAL=150] [BENCH_CACHE=DIR] ci/bench/when_calm.sh BIN THRESHOLD COMMAND [ARGS...]
#   e.g.   ci/bench/when_calm.sh target/release/study 4.85e6 ci/bench/scaling.sh target/release/study 6500 8 2000
# Probes are skipped while the file /tmp/sandpile-busy exists (touch it while you build).
set -euo pipefail
B=$1; T=$2; shift 2
CACHE=${BENCH_CACHE:-target/release/bench-cache}
probe() {
  "$B" bench --particles 6500 --steps 1000 --threads 1 --cache-dir "$CACHE" 2>/dev/null |
    python3 -c 'import sys, json; print(json.loads(sys.stdin.read())["particle_steps_per_second"])'
}
calm() { python3 -c "import sys; sys.exit(0 if float('$1') >= float('$T') else 1)"; }
while true; do
  if [ ! -e /tmp/sandpile-busy ]; then
    r=$(probe)
    echo "$(date -u +%H:%M:%S) one thread at N = 6500: $r" >&2
    if calm "$r"; then
      r2=$(probe)
      echo "$(date -u +%H:%M:%S) again: $r2" >&2
      if calm "$r2"; then
        echo "$(date -u +%H:%M:%S) calm: running $*" >&2
        exec "$@"
      fi
    fi
  fi
  sleep "${INTERVAL:-150}"
done
