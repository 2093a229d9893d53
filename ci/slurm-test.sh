#!/usr/bin/env bash
# Integration test of `study slurm` on a real single-node Slurm (ci/slurm-up.sh):
#
#   1. a 2-job test study (ci/studies/slurm-test.json) submitted with `study slurm`: waits for
#      the array and the afterany reducer, then checks that every stored state's particle and
#      contact columns equal, bit for bit, those of a local `study run` of the same manifest;
#   2. a variant whose `line` group times out while pouring (pour.max_time 0.01 s, a run-time
#      failure, not a validation error): the reducer must still run and report the failed job,
#      and a second `study slurm` on the same output must resubmit that job only (1 task).
#
#   bash ci/slurm-test.sh        (from anywhere; builds the release binary if needed)
#
# Exit codes: 0 pass; 77 skipped (this machine cannot run Slurm; "SKIPPED: reason" printed);
# anything else: failure. Prints the time from submit to reduced results.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD

WAIT=${SLURM_TEST_TIMEOUT:-300}
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN { printf "%.1f", b - a }'; }
log() { echo "slurm-test: $*" >&2; }
fail() {
    log "FAIL: $*"
    exit 1
}

set +e
up=$(bash ci/slurm-up.sh)
rc=$?
set -e
if [[ $rc == 77 ]]; then
    echo "SKIPPED: slurm-test: this machine cannot run Slurm (reason above, from ci/slurm-up.sh)"
    exit 77
fi
[[ $rc == 0 ]] || fail "ci/slurm-up.sh exited $rc"
eval "$up"
export SLURM_CONF SLURM_TEST_DIR
trap 'bash ci/slurm-down.sh "$SLURM_TEST_DIR" || true' EXIT
log "cluster up ($SLURM_TEST_DIR)"

cargo build --release --quiet --bin study
STUDY=$ROOT/target/release/study
MANIFEST=$ROOT/ci/studies/slurm-test.json
W=$SLURM_TEST_DIR/study
mkdir -p "$W"

PY=$ROOT/target/ci-venv/bin/python
if ! "$PY" -c 'import pyarrow' 2>/dev/null; then
    [[ -x $PY ]] || python3 -m venv "$ROOT/target/ci-venv"
    "$PY" -m pip install --quiet --disable-pip-version-check pyarrow numpy
fi

# wait_reduced OUTPUT REDUCER_ID: until the reducer has run and left squeue (it starts only
# once every array task has ended), at most $WAIT s.
wait_reduced() {
    local out=$1 id=$2 deadline=$((SECONDS + WAIT)) q last=
    while :; do
        q=$(squeue -h --me -o '%i %T %r' 2>/dev/null || true)
        if [[ $q != "$last" ]]; then
            [[ -z $q ]] || while read -r line; do log "squeue: $line"; done <<<"$q"
            last=$q
        fi
        if [[ -e $out/slurm/logs/reduce_$id.out ]] && ! squeue -h --me -o '%i' 2>/dev/null | grep -qx "$id"; then
            return 0
        fi
        if ((SECONDS >= deadline)); then
            log "FAIL: reducer $id not finished after $WAIT s"
            squeue >&2 || true
            tail -n 20 "$SLURM_TEST_DIR"/log/slurmctld.log >&2 || true
            tail -n 20 "$out"/slurm/logs/* >&2 || true
            exit 1
        fi
        sleep 0.3
    done
}
# submit OUTPUT MANIFEST: `study slurm`, sets ARRAY and REDUCER.
submit() {
    local text
    text=$("$STUDY" slurm "$2" --output "$1" --time 10:00) || fail "study slurm $2 exited $?"
    echo "$text" >&2
    ARRAY=$(sed -n 's/^array_job_id=//p' <<<"$text")
    REDUCER=$(sed -n 's/^reducer_job_id=//p' <<<"$text")
    [[ $ARRAY =~ ^[0-9]+$ && $REDUCER =~ ^[0-9]+$ ]] || fail "no job ids from study slurm: $text"
}
tasks_of() { "$PY" -c 'import json,sys; print(len(json.load(open(sys.argv[1]))["job_indices"]))' "$1/slurm/submission.json"; }

# ---------------------------------------------------------------------------------------------
# 1. The study on Slurm, compared with a local run.
t0=$(now)
submit "$W/slurm-out" "$MANIFEST"
[[ $(tasks_of "$W/slurm-out") == 2 ]] || fail "the first submission should have 2 tasks"
"$STUDY" status "$MANIFEST" --output "$W/slurm-out" >&2 || true
wait_reduced "$W/slurm-out" "$REDUCER"
t_reduced=$(since "$t0")
log "submit → reduced results: ${t_reduced} s (2 jobs of 40 particles, array $ARRAY, reducer $REDUCER)"
grep -q "every job done, results reduced" "$W/slurm-out/slurm/logs/reduce_$REDUCER.out" ||
    fail "reducer did not report success: $(cat "$W/slurm-out/slurm/logs/reduce_$REDUCER".*)"
"$STUDY" status "$MANIFEST" --output "$W/slurm-out" >&2 || fail "study status: not every job done"
"$STUDY" reduce "$MANIFEST" --output "$W/slurm-out" >&2 || fail "study reduce after the array"
for f in "$W"/slurm-out/slurm/logs/"${ARRAY}"_*.out; do
    grep -q "runs job" "$f" || fail "$f does not say which job it ran"
done
text=$("$STUDY" slurm "$MANIFEST" --output "$W/slurm-out")
grep -q "nothing to submit" <<<"$text" || fail "a done study was submitted again: $text"

t1=$(now)
"$STUDY" run "$MANIFEST" --output "$W/local-out" --progress lines 2>/dev/null ||
    fail "local study run failed"
log "local study run: $(since "$t1") s"
"$PY" ci/compare_states.py "$W/local-out" "$W/slurm-out" >&2 ||
    fail "Slurm results differ from the local run"

# ---------------------------------------------------------------------------------------------
# 2. One job fails at run time: the reducer still runs and names it; a second submission
# resubmits that job only.
BROKEN=$W/slurm-test-broken.json
sed 's/{ "name": "line", "protocol": "line_source", "replicas": 1 }/{ "name": "line", "protocol": "line_source", "replicas": 1, "pour": { "max_time": 0.01 } }/' \
    "$MANIFEST" >"$BROKEN"
grep -q max_time "$BROKEN" || fail "could not make the broken manifest"
"$STUDY" validate "$BROKEN" >/dev/null || fail "the broken manifest should still validate"
failed_id=$("$STUDY" validate "$BROKEN" --jobs | awk '$1 ~ /^line-/ {print $1}')
submit "$W/broken-out" "$BROKEN"
wait_reduced "$W/broken-out" "$REDUCER"
out=$(cat "$W/broken-out/slurm/logs/reduce_$REDUCER.out" "$W/broken-out/slurm/logs/reduce_$REDUCER.err")
grep -q "1 of 2 jobs not done" <<<"$out" || fail "the reducer did not report 1 job not done: $out"
grep -q "$failed_id: failed (pouring did not finish" <<<"$out" ||
    fail "the reducer did not name the failed job $failed_id: $out"
log "reducer $REDUCER ran after the failed task and reported $failed_id"
if "$STUDY" status "$BROKEN" --output "$W/broken-out" >/dev/null; then
    fail "study status exited 0 with a failed job"
fi
first=$ARRAY
submit "$W/broken-out" "$BROKEN"
[[ $(tasks_of "$W/broken-out") == 1 ]] || fail "the resubmission should have exactly 1 task"
wait_reduced "$W/broken-out" "$REDUCER"
grep -q "runs job" "$W/broken-out/slurm/logs/${ARRAY}_0.out" || fail "the resubmitted task did not run"
[[ ! -e $W/broken-out/slurm/logs/${ARRAY}_1.out ]] || fail "the resubmission ran a second task"
attempts=$("$PY" -c 'import json,sys; print(len(json.load(open(sys.argv[1]))["attempts"]))' \
    "$W/broken-out/jobs/$failed_id/job.json")
[[ $attempts == 2 ]] || fail "the failed job should have 2 attempts, has $attempts"
log "array $first: 2 tasks, 1 failed; resubmission $ARRAY: 1 task ($failed_id, attempt 2)"

echo "slurm-test: passed; submit → reduced results ${t_reduced} s"
