#!/usr/bin/env bash
# Smoke test of the single-node Slurm test cluster: up, a 3-task job array, a reducer that
# depends on it with afterany, bounded wait, checks on the files they wrote, down.
#
#   bash ci/slurm-smoke.sh [--generator]
#
# With --generator, also runs the Rust tests of src/slurm that need a real Slurm (ignored by
# default: `cargo test --release --lib slurm -- --ignored`) on the same cluster: generated array
# and reducer scripts submitted with sbatch, squeue parsed, --signal=B:USR1 delivered.
#
# Exit codes: 0 pass; 77 this machine cannot run Slurm (skipped, with the reason printed);
# anything else: failure. Outcomes are checked through files, not through Slurm: squeue
# forgets finished jobs and there is no accounting database.
set -euo pipefail
cd "$(dirname "$0")/.."

WAIT=${SLURM_SMOKE_TIMEOUT:-120}
GENERATOR=0
case ${1:-} in
'') ;;
--generator) GENERATOR=1 ;;
*)
    echo "usage: $0 [--generator]" >&2
    exit 2
    ;;
esac
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
log() { echo "slurm-smoke: $*" >&2; }

t0=$(now)
set +e
up=$(bash ci/slurm-up.sh)
rc=$?
set -e
if [[ $rc == 77 ]]; then
    echo "SKIPPED: slurm-smoke: this machine cannot run Slurm (see the message above)"
    exit 77
fi
[[ $rc == 0 ]] || {
    log "FAIL: ci/slurm-up.sh exited $rc"
    exit 1
}
eval "$up"
export SLURM_CONF SLURM_TEST_DIR
trap 'bash ci/slurm-down.sh "$SLURM_TEST_DIR" || true' EXIT
t_up=$(since "$t0")
log "cluster up in ${t_up} s ($SLURM_TEST_DIR)"

W=$SLURM_TEST_DIR/jobs/smoke
mkdir -p "$W"

t1=$(now)
# Job array: every task writes its index and where it ran, atomically (tmp then rename); task 2
# then fails (exit 3), so the reducer below must run all the same (afterany, not afterok).
# shellcheck disable=SC2016 # expanded by the job's shell, not here
array_id=$(sbatch --parsable --job-name=smoke-array --array=0-2 --chdir="$W" \
    --output="$W/array_%A_%a.out" --error="$W/array_%A_%a.err" --export=ALL \
    --wrap 'echo "task $SLURM_ARRAY_TASK_ID of $SLURM_ARRAY_JOB_ID on $(hostname -s)" > task_$SLURM_ARRAY_TASK_ID.tmp && mv task_$SLURM_ARRAY_TASK_ID.tmp task_$SLURM_ARRAY_TASK_ID.txt; [ $SLURM_ARRAY_TASK_ID != 2 ] || exit 3')
array_id=${array_id%%;*}
[[ $array_id =~ ^[0-9]+$ ]] || {
    log "FAIL: sbatch returned no job id: '$array_id'"
    exit 1
}
# Reducer: afterany, so it runs whatever the tasks' outcome; records what it saw.
# shellcheck disable=SC2016 # expanded by the job's shell, not here
reduce_id=$(sbatch --parsable --job-name=smoke-reduce --dependency="afterany:$array_id" \
    --chdir="$W" --output="$W/reduce_%j.out" --error="$W/reduce_%j.err" --export=ALL \
    --wrap 'n=$(ls task_*.txt | wc -l); { echo "tasks=$n"; cat task_*.txt; } > reduce.tmp && mv reduce.tmp reduce.txt')
reduce_id=${reduce_id%%;*}
log "submitted array $array_id and reducer $reduce_id (afterany:$array_id)"

deadline=$((SECONDS + WAIT))
last=
while :; do
    q=$(squeue -h -j "$array_id,$reduce_id" -o '%i %T %r' 2>/dev/null || true)
    if [[ $q != "$last" && -n $q ]]; then
        while read -r line; do log "squeue: $line"; done <<<"$q"
        last=$q
    fi
    [[ -z $q && -s $W/reduce.txt ]] && break
    if ((SECONDS >= deadline)); then
        log "FAIL: jobs not finished after ${WAIT} s"
        squeue >&2 || true
        ls -la "$W" >&2
        tail -n 20 "$SLURM_TEST_DIR"/log/slurmctld.log >&2
        exit 1
    fi
    sleep 0.5
done
t_jobs=$(since "$t1")

fail=0
for i in 0 1 2; do
    want="task $i of $array_id on $(hostname -s)"
    got=$(cat "$W/task_$i.txt" 2>/dev/null || true)
    if [[ $got != "$want" ]]; then
        log "FAIL: task_$i.txt holds '$got', want '$want'"
        fail=1
    fi
    [[ -e $W/array_${array_id}_$i.out ]] || {
        log "FAIL: missing --output file array_${array_id}_$i.out"
        fail=1
    }
done
# Task 2 must have failed, and the reducer run anyway. Slurm still knows the finished jobs here
# (MinJobAge=300 in the test cluster); a study must not rely on that, only this check does.
t2=$(scontrol -o show job "${array_id}_2" 2>/dev/null | grep -o 'JobState=[A-Z_]* .*ExitCode=[0-9:]*' |
    sed 's/ .* / /' || true)
if [[ $t2 != "JobState=FAILED ExitCode=3:0" ]]; then
    log "FAIL: task 2 should be 'JobState=FAILED ExitCode=3:0', scontrol says '$t2'"
    fail=1
fi
if [[ $(head -n 1 "$W/reduce.txt") != tasks=3 ]]; then
    log "FAIL: the reducer saw '$(head -n 1 "$W/reduce.txt")', want tasks=3 (ran before the array ended?)"
    fail=1
fi
[[ -e $W/reduce_$reduce_id.out ]] || {
    log "FAIL: missing reducer --output file"
    fail=1
}
for f in "$W"/*.err; do
    if [[ -s $f ]]; then
        log "FAIL: stderr in $f:"
        cat "$f" >&2
        fail=1
    fi
done

passed=0
failed=0
if [[ $fail == 0 ]]; then passed=$((passed + 1)); else failed=$((failed + 1)); fi
log "array + reducer finished in ${t_jobs} s after submit; cluster up ${t_up} s"

if [[ $GENERATOR == 1 ]]; then
    t2=$(now)
    if cargo test --release --lib slurm -- --ignored --test-threads=2 >&2; then
        passed=$((passed + 1))
    else
        log "FAIL: the real-Slurm tests of src/slurm"
        failed=$((failed + 1))
    fi
    log "generator tests on Slurm: $(since "$t2") s (cargo build included)"
fi

log "total $(since "$t0") s (before down)"
echo "slurm-smoke: $passed passed, $failed failed"
[[ $failed == 0 ]]
