#!/usr/bin/env bash
# Bring up a single-node Slurm test cluster on this machine, without systemd.
#
#   bash ci/slurm-up.sh [DIR]
#
# Installs slurmctld, slurmd, slurm-client and munge from the distribution (if missing), then
# keeps every file of the cluster under DIR (default: a fresh `mktemp -d`): munge key, socket,
# slurm.conf, spool and state directories, logs and pid files. Starts munged, slurmctld and
# slurmd in the background, records their pids in DIR/pids/, and waits until the node is idle.
#
# On success prints, on stdout, lines to `eval` or to source:
#   SLURM_TEST_DIR=/tmp/tmp.XXXX
#   SLURM_CONF=/tmp/tmp.XXXX/etc/slurm.conf
# Every other message goes to stderr. Stop it with `bash ci/slurm-down.sh DIR`.
#
# Exit codes: 0 up and idle; 77 this machine cannot run Slurm (skip, not a failure: not root,
# packages cannot be installed, ...); 1 anything else (the daemons' logs are printed).
#
# Idempotent-ish: run again on a DIR whose daemons are still alive, it only waits for the node
# and prints the same lines. Ports are Slurm's defaults (6817/6818): one cluster per machine.
set -euo pipefail

SKIP=77
TIMEOUT=${SLURM_UP_TIMEOUT:-60}

log() { echo "slurm-up: $*" >&2; }
skip() {
    log "cannot run Slurm here: $*"
    exit "$SKIP"
}
die() {
    log "error: $*"
    exit 1
}

# ---------------------------------------------------------------------------------------------
# Packages.
need_install=0
for exe in slurmctld slurmd sbatch squeue sinfo munged; do
    PATH=$PATH:/usr/sbin:/sbin command -v "$exe" >/dev/null 2>&1 || need_install=1
done
export PATH=$PATH:/usr/sbin:/sbin

if [[ $need_install == 1 ]]; then
    [[ $(id -u) == 0 ]] || skip "packages missing and not root (uid $(id -u)); cannot apt-get install"
    command -v apt-get >/dev/null 2>&1 || skip "packages missing and no apt-get on this machine"
    # Block the post-install scripts from starting services (there is no init system to ask,
    # and a packaged munged/slurmctld on the default paths would get in the way). Keep an
    # existing policy-rc.d untouched; remove only the one created here.
    policy=/usr/sbin/policy-rc.d
    created_policy=0
    if [[ ! -e $policy ]]; then
        printf '#!/bin/sh\n# temporary, from ci/slurm-up.sh\nexit 101\n' >"$policy"
        chmod 0755 "$policy"
        created_policy=1
    fi
    remove_policy() { if [[ $created_policy == 1 ]]; then rm -f "$policy"; fi; }
    trap remove_policy EXIT
    log "installing slurmctld slurmd slurm-client munge"
    export DEBIAN_FRONTEND=noninteractive
    if ! apt-get install -y --no-install-recommends slurmctld slurmd slurm-client munge \
        >/tmp/slurm-up-apt.log 2>&1; then
        log "apt-get install failed; running apt-get update and retrying"
        if ! { apt-get update && apt-get install -y --no-install-recommends \
            slurmctld slurmd slurm-client munge; } >>/tmp/slurm-up-apt.log 2>&1; then
            tail -n 20 /tmp/slurm-up-apt.log >&2
            remove_policy
            skip "apt-get install of slurmctld slurmd slurm-client munge failed (log: /tmp/slurm-up-apt.log)"
        fi
    fi
    remove_policy
    trap - EXIT
    for exe in slurmctld slurmd sbatch squeue sinfo munged; do
        command -v "$exe" >/dev/null 2>&1 || skip "$exe still missing after installing the packages"
    done
fi
[[ $(id -u) == 0 ]] || skip "slurmd must run as root (uid $(id -u))"
[[ -r /proc/self/status ]] || skip "no /proc: proctrack/linuxproc needs it"

# ---------------------------------------------------------------------------------------------
# Helpers over pid files.

# alive PID: true while the process exists and is neither a zombie nor dead. `kill -0` alone
# is not enough: an exited daemon can stay visible to it for seconds on this machine.
alive() {
    local pid=$1 state
    [[ -n $pid && -r /proc/$pid/status ]] || return 1
    state=$(awk '/^State:/ {print $2; exit}' "/proc/$pid/status" 2>/dev/null) || return 1
    [[ -n $state && $state != Z && $state != X ]]
}
pid_of() { [[ -s $1 ]] && tr -dc '0-9' <"$1"; }

# ---------------------------------------------------------------------------------------------
# Directory layout.
if [[ $# -ge 1 && -n $1 ]]; then
    DIR=$1
    mkdir -p "$DIR"
else
    DIR=$(mktemp -d "${TMPDIR:-/tmp}/slurm-test.XXXXXX")
fi
DIR=$(cd "$DIR" && pwd -P)
# munged refuses to use a key, socket or log under a directory writable by others (without
# the sticky bit), all the way up to /.
chmod 0755 "$DIR"
mkdir -p "$DIR"/{etc,munge,munge/run,log,run,pids,spool/slurmd,state,jobs}
chmod 0755 "$DIR/munge"
chmod 0755 "$DIR/munge/run"

CONF=$DIR/etc/slurm.conf
SOCKET=$DIR/munge/run/munge.socket.2
HOST=$(hostname -s)

dump_logs() {
    local f
    for f in "$DIR"/log/*.log; do
        [[ -s $f ]] || continue
        echo "---- $f (last 25 lines)" >&2
        tail -n 25 "$f" >&2
    done
}
# On failure, stop whatever this run started (a caller's trap only exists once this script has
# succeeded), unless SLURM_UP_KEEP=1 asks to keep the directory and daemons for inspection.
fail() {
    log "error: $*"
    dump_logs
    if [[ ${SLURM_UP_KEEP:-0} == 1 ]]; then
        log "SLURM_UP_KEEP=1: $DIR left as is; stop with: bash ci/slurm-down.sh $DIR"
    else
        bash "$(dirname "${BASH_SOURCE[0]}")/slurm-down.sh" "$DIR" || true
    fi
    exit 1
}

# slurmctld and slurmd listen on Slurm's default ports: one test cluster per machine.
port_busy() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
for d in slurmctld:6817 slurmd:6818; do
    if ! alive "$(pid_of "$DIR/pids/${d%:*}.pid")" && port_busy "${d#*:}"; then
        fail "port ${d#*:} is already in use (another Slurm on this machine?); ${d%:*} cannot start"
    fi
done

# ---------------------------------------------------------------------------------------------
# munge.
if ! alive "$(pid_of "$DIR/pids/munged.pid")"; then
    if [[ ! -s $DIR/munge/munge.key ]]; then
        if command -v mungekey >/dev/null 2>&1; then
            mungekey --create --keyfile="$DIR/munge/munge.key" --force >/dev/null
        else
            dd if=/dev/urandom of="$DIR/munge/munge.key" bs=1024 count=1 status=none
        fi
    fi
    chmod 0400 "$DIR/munge/munge.key"
    rm -f "$SOCKET" "$SOCKET.lock"
    setsid munged --foreground --force \
        --key-file="$DIR/munge/munge.key" \
        --socket="$SOCKET" \
        --pid-file="$DIR/run/munged.pid" \
        --log-file="$DIR/log/munged.log" \
        --seed-file="$DIR/munge/munged.seed" \
        </dev/null >>"$DIR/log/munged.stdout.log" 2>&1 &
    echo $! >"$DIR/pids/munged.pid"
    for _ in $(seq 1 50); do
        [[ -S $SOCKET ]] && break
        alive "$(pid_of "$DIR/pids/munged.pid")" || fail "munged exited at start"
        sleep 0.1
    done
    [[ -S $SOCKET ]] || fail "munged did not create its socket $SOCKET within 5 s"
fi
if ! munge --socket="$SOCKET" -n </dev/null | unmunge --socket="$SOCKET" >/dev/null 2>&1; then
    fail "munge round trip through $SOCKET failed"
fi

# ---------------------------------------------------------------------------------------------
# slurm.conf, with the node line as this machine reports it.
node_line=$(SLURM_CONF=/dev/null slurmd -C 2>/dev/null | grep '^NodeName=' | head -n 1) || true
[[ -n $node_line ]] || fail "slurmd -C printed no NodeName line"
# slurmd -C names the node by its short host name; keep the line's hardware, pin the name.
node_line="NodeName=$HOST ${node_line#NodeName=* }"

cat >"$CONF.tmp" <<EOF
# Single-node test cluster written by ci/slurm-up.sh; every path is under $DIR.
ClusterName=sandpile-test
SlurmctldHost=$HOST
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
AuthInfo=socket=$SOCKET
MpiDefault=none
SwitchType=switch/none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
JobCompType=jobcomp/none
SchedulerType=sched/backfill
SchedulerParameters=bf_interval=1,sched_interval=1
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
SlurmctldTimeout=30
SlurmdTimeout=30
InactiveLimit=0
KillWait=5
MailProg=/bin/true
MinJobAge=300
SlurmctldPidFile=$DIR/run/slurmctld.pid
SlurmdPidFile=$DIR/run/slurmd.pid
SlurmctldLogFile=$DIR/log/slurmctld.log
SlurmdLogFile=$DIR/log/slurmd.log
SlurmdSpoolDir=$DIR/spool/slurmd
StateSaveLocation=$DIR/state
SlurmctldDebug=info
SlurmdDebug=info
$node_line State=UNKNOWN
PartitionName=debug Nodes=$HOST Default=YES MaxTime=INFINITE State=UP
EOF
if [[ -s $CONF ]] && { alive "$(pid_of "$DIR/pids/slurmctld.pid")" ||
    alive "$(pid_of "$DIR/pids/slurmd.pid")"; }; then
    # Daemons of this directory still run on the existing file: leave it as they read it.
    cmp -s "$CONF.tmp" "$CONF" || log "daemons running: keeping the existing $CONF"
    rm -f "$CONF.tmp"
else
    mv "$CONF.tmp" "$CONF"
fi
export SLURM_CONF=$CONF

# ---------------------------------------------------------------------------------------------
# slurmctld and slurmd, in the foreground of a background session so the pid is theirs.
start_daemon() {
    local name=$1 port=$2
    shift 2
    if alive "$(pid_of "$DIR/pids/$name.pid")"; then
        return 0
    fi
    if port_busy "$port"; then
        fail "port $port is already in use (another Slurm on this machine?); $name not started"
    fi
    setsid "$name" -D "$@" </dev/null >>"$DIR/log/$name.stdout.log" 2>&1 &
    echo $! >"$DIR/pids/$name.pid"
}

start_daemon slurmctld 6817 -f "$CONF" -i
for _ in $(seq 1 100); do
    scontrol ping 2>/dev/null | grep -q 'is UP' && break
    alive "$(pid_of "$DIR/pids/slurmctld.pid")" || fail "slurmctld exited at start"
    sleep 0.1
done
start_daemon slurmd 6818 -f "$CONF"

# ---------------------------------------------------------------------------------------------
# Wait until the node is idle.
deadline=$((SECONDS + TIMEOUT))
state=
while :; do
    for d in slurmctld slurmd munged; do
        alive "$(pid_of "$DIR/pids/$d.pid")" || fail "$d exited (state so far: '${state:-none}')"
    done
    state=$(sinfo -h -N -n "$HOST" -o '%t' 2>/dev/null | head -n 1 | tr -d ' ') || state=
    [[ $state == idle ]] && break
    if ((SECONDS >= deadline)); then
        fail "node $HOST not idle after ${TIMEOUT} s (sinfo state: '${state:-no answer}')"
    fi
    sleep 0.5
done

log "node $HOST idle ($(sinfo -h -N -o '%c CPUs, %m MB' | head -n 1)); stop with: bash ci/slurm-down.sh $DIR"
echo "SLURM_TEST_DIR=$DIR"
echo "SLURM_CONF=$CONF"
