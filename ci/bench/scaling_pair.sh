#!/usr/bin/env bash
# Two-thread scaling of two `study` binaries, paired: in each round A on one thread and on two,
# then B on one and on two (the order alternates between rounds), so that the host's drift
# hits both alike; prints each round's 2T/1T of A and of B, their medians and A's over B's.
#   usage: ci/bench/scaling_pair.sh A B N [ROUNDS=8] [STEPS=1500]
#   e.g.   ci/bench/scaling_pair.sh target/release/study /tmp/study-old 6500 10 1500
# Stop other work on the machine first (a background study: kill -STOP its pid).
set -euo pipefail
A=$1; B=$2; N=$3; R=${4:-8}; S=${5:-1500}
CACHE=${BENCH_CACHE:-target/release/bench-cache}
rate() {
  "$1" bench --particles "$N" --steps "$S" --threads "$2" --cache-dir "$CACHE" 2>/dev/null |
    python3 -c 'import sys, json; print(json.loads(sys.stdin.read())["particle_steps_per_second"])'
}
for r in $(seq "$R"); do
  if [ $((r % 2)) = 1 ]; then
    a1=$(rate "$A" 1); a2=$(rate "$A" 2); b1=$(rate "$B" 1); b2=$(rate "$B" 2)
  else
    b1=$(rate "$B" 1); b2=$(rate "$B" 2); a1=$(rate "$A" 1); a2=$(rate "$A" 2)
  fi
  echo "$a1 $a2 $b1 $b2"
done | python3 -c '
import sys, statistics as st
rows = [list(map(float, l.split())) for l in sys.stdin]
sa = [r[1] / r[0] for r in rows]; sb = [r[3] / r[2] for r in rows]
q = [a / b for a, b in zip(sa, sb)]
for a, b in zip(sa, sb):
    print("  A 2T/1T %.3f  B 2T/1T %.3f" % (a, b))
print("N=%s scaling A median %.3f  B median %.3f  A/B paired median %.3f (min %.3f, max %.3f)"
      % (sys.argv[1], st.median(sa), st.median(sb), st.median(q), min(q), max(q)))' "$N"
