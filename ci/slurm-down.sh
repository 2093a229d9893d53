#!/usr/bin/env bash
# Stop the test cluster that ci/slurm-up.sh started in DIR, and remove DIR.
#
#   bash ci/slurm-down.sh DIR
#
# Stops exactly the daemons whose pids slurm-up.sh recorded in DIR/pids/ (never by process
# name): slurmd, then slurmctld, then munged; SIGTERM, then SIGKILL after a grace period. A
# process counts as gone when /proc/PID/status is missing or its State is Z or X: an exited
# daemon can stay visible to `kill -0` for seconds on this machine. A pid is signalled only
# while /proc/PID/cmdline still names the daemon it was recorded for, so a recycled pid is
# never hit. Safe to run twice, and on a half-started cluster.
set -euo pipefail

log() { echo "slurm-down: $*" >&2; }

[[ $# -eq 1 && -n $1 ]] || {
    echo "usage: $0 DIR" >&2
    exit 2
}
DIR=$1
if [[ ! -d $DIR ]]; then
    log "$DIR does not exist: nothing to stop"
    exit 0
fi
DIR=$(cd "$DIR" && pwd -P)
[[ $DIR != / ]] || {
    log "refusing DIR=/"
    exit 2
}

alive() {
    local pid=$1 state
    [[ -n $pid && -r /proc/$pid/status ]] || return 1
    state=$(awk '/^State:/ {print $2; exit}' "/proc/$pid/status" 2>/dev/null) || return 1
    [[ -n $state && $state != Z && $state != X ]]
}
# ours PID NAME: the process's command line still starts with the daemon we recorded.
ours() {
    local cmd
    cmd=$(tr '\0' ' ' <"/proc/$1/cmdline" 2>/dev/null) || return 1
    [[ $cmd == "$2 "* || $cmd == */"$2 "* ]]
}

GRACE=${SLURM_DOWN_GRACE:-15}
status=0

# Jobs still queued or running on this cluster: cancel them through its own slurmctld first, so
# no slurmstepd or job process outlives slurmd. Only this cluster's jobs: SLURM_CONF is its file.
conf=$DIR/etc/slurm.conf
ctld=$(tr -dc '0-9' <"$DIR/pids/slurmctld.pid" 2>/dev/null || true)
if [[ -s $conf ]] && alive "$ctld" && command -v squeue >/dev/null 2>&1; then
    export SLURM_CONF=$conf
    jobs=$(timeout 10 squeue -h -o %A 2>/dev/null | sort -u | tr '\n' ' ' || true)
    if [[ -n ${jobs// /} ]]; then
        log "cancelling jobs still on the cluster: $jobs"
        # shellcheck disable=SC2086 # one id per word
        timeout 10 scancel $jobs 2>/dev/null || true
        # squeue lists pending, running and completing jobs by default (not cancelled ones).
        deadline=$((SECONDS + GRACE))
        while [[ -n $(timeout 10 squeue -h -o %A 2>/dev/null | head -c 1) ]] &&
            ((SECONDS < deadline)); do
            sleep 0.5
        done
    fi
fi
for name in slurmd slurmctld munged; do
    pidfile=$DIR/pids/$name.pid
    [[ -s $pidfile ]] || continue
    pid=$(tr -dc '0-9' <"$pidfile")
    if ! alive "$pid"; then
        rm -f "$pidfile"
        continue
    fi
    if ! ours "$pid" "$name"; then
        log "pid $pid from $pidfile is no longer $name; not signalling it"
        rm -f "$pidfile"
        continue
    fi
    kill -TERM "$pid" 2>/dev/null || true
    deadline=$((SECONDS + GRACE))
    while alive "$pid" && ((SECONDS < deadline)); do sleep 0.2; done
    if alive "$pid"; then
        log "$name (pid $pid) still running after ${GRACE} s: SIGKILL"
        kill -KILL "$pid" 2>/dev/null || true
        deadline=$((SECONDS + 10))
        while alive "$pid" && ((SECONDS < deadline)); do sleep 0.2; done
    fi
    if alive "$pid"; then
        log "error: $name (pid $pid) did not exit"
        status=1
    else
        log "stopped $name (pid $pid)"
        rm -f "$pidfile"
    fi
done

if [[ $status == 0 ]]; then
    rm -rf -- "$DIR"
    log "removed $DIR"
else
    log "left $DIR in place: a daemon is still running"
fi
exit "$status"
