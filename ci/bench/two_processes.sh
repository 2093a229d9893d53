#!/usr/bin/env bash
# What two threads lose against two processes: in each round the same cached heap is timed on
# one thread alone, on one thread in two processes at once (their rates summed), and on two
# threads; prints each round and the medians. Two processes share the cores' memory but no
# hand-outs, so two threads over two processes is what the engine's parallel steps cost.
#   usage: ci/bench/two_processes.sh BIN N [ROUNDS=5] [STEPS=2000]
#   e.g.   ci/bench/two_processes.sh target/release/study 6500 8 2000
# Stop other work on the machine first (a background study: kill -STOP its pid).
set -euo pipefail
B=$1; N=$2; R=${3:-5}; S=${4:-2000}
CACHE=${BENCH_CACHE:-target/release/bench-cache}
rate() {
  "$B" bench --particles "$N" --steps "$S" --threads "$1" --cache-dir "$CACHE" 2>/dev/null |
    python3 -c 'import sys, json; print(json.loads(sys.stdin.read())["particle_steps_per_second"])'
}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
for _ in $(seq "$R"); do
  alone=$(rate 1)
  rate 1 > "$out/a" & rate 1 > "$out/b"; wait
  echo "$alone $(cat "$out/a") $(cat "$out/b") $(rate 2)"
done | python3 -c '
import sys, statistics as st
rows = [list(map(float, l.split())) for l in sys.stdin]
for a, b1, b2, c in rows:
    print("  1T %.3e  two processes %.3e + %.3e = %.3fx  2T %.3fx  2T / two processes %.3f"
          % (a, b1, b2, (b1 + b2) / a, c / a, c / (b1 + b2)))
m = lambda f: st.median(f(r) for r in rows)
print("N=%s medians: two processes %.3fx one, two threads %.3fx one, two threads / two processes %.3f"
      % (sys.argv[1], m(lambda r: (r[1] + r[2]) / r[0]), m(lambda r: r[3] / r[0]),
         m(lambda r: r[3] / (r[1] + r[2]))))' "$N"
