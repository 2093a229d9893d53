#!/usr/bin/env bash
# Paired engine timing: two `study` binaries (or wrappers) run back to back in each round, so
# that the host's drift hits both alike; prints each round and the medians.
#   usage: ci/bench/pair.sh A B N THREADS [ROUNDS=3] [STEPS=2000]
#   e.g.   ci/bench/pair.sh target/release/study /tmp/study-old 6500 1 6 2000
# Both time the same cached packing (BENCH_CACHE, default target/release/bench-cache: a packing
# built by another binary could differ in round-off). Needs python3. Stop other work on the
# machine first (a background study: kill -STOP its pid).
set -euo pipefail
A=$1; B=$2; N=$3; T=$4; R=${5:-3}; S=${6:-2000}
CACHE=${BENCH_CACHE:-target/release/bench-cache}
rate() {
  "$1" bench --particles "$N" --steps "$S" --threads "$T" --cache-dir "$CACHE" 2>/dev/null |
    python3 -c 'import sys, json; print(json.loads(sys.stdin.read())["particle_steps_per_second"])'
}
for _ in $(seq "$R"); do echo "$(rate "$A") $(rate "$B")"; done | python3 -c '
import sys, statistics as st
rows = [tuple(map(float, l.split())) for l in sys.stdin]
for a, b in rows:
    print("  A %.3e  B %.3e  A/B %.3f" % (a, b, a / b))
print("N=%s T=%s median A %.3e B %.3e  ratio median %.3f" % (sys.argv[1], sys.argv[2],
      st.median(r[0] for r in rows), st.median(r[1] for r in rows),
      st.median(r[0] / r[1] for r in rows)))' "$N" "$T"
