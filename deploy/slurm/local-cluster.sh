#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, for trying and testing Slurm job scripts: its own
# munged, slurmctld and slurmd, with every file they write (munge key, slurm.conf, state,
# spool, pid files, logs) under DIR and two free TCP ports of their own, so that clusters in
# two DIRs (e.g. concurrent tests) do not collide and nothing under /etc or /run is touched.
#
#   deploy/slurm/local-cluster.sh start DIR    # then: export SLURM_CONF=DIR/slurm.conf (or: . DIR/env.sh)
#   deploy/slurm/local-cluster.sh status DIR   # each daemon's state and sinfo's
#   deploy/slurm/local-cluster.sh stop DIR     # stops the three daemons; DIR's files (logs) stay
#
# stop leaves running jobs running (scancel them first to end them); start DIR again takes
# them back (DIR keeps its ports and state: job ids go on from the last).
#
# One partition, `debug` (the default, no time limit), on one node named `hostname -s` with all
# of `nproc`'s CPUs and the memory less 1 GiB; jobs run as their users (start needs root), with
# SIGTERM on scancel or timeout and SIGKILL 10 s later. Installs the Debian packages slurmctld
# slurmd slurm-client munge with apt-get when Slurm is missing.
# Exit status: 0 done (status: all three daemons run), 1 failed (status: not all run),
# 2 bad arguments, 3 Slurm cannot be installed or run here (not root, no apt-get, or the
# install failed): tests skip on 3.
set -euo pipefail
me=local-cluster.sh
export PATH="$PATH:/usr/sbin:/sbin"
packages="slurmctld slurmd slurm-client munge"
daemons=(slurmd slurmctld munged)

usage() { echo "$me: usage: $me start|stop|status DIR (or --help)" >&2; exit 2; }
[[ "${1:-}" == -h || "${1:-}" == --help ]] && { awk 'NR > 1 && /^#/ { sub(/^# ?/, ""); print; next } NR > 1 { exit }' "$0"; exit 0; }
[[ $# -eq 2 && "$1" =~ ^(start|stop|status)$ && -n "$2" ]] || usage
command=$1 dir=$2

# pid of DIR's daemon $1 when it runs: its pid file names a live process of that name whose
# command line names DIR (so a stale pid file whose pid was reused is not taken for it).
daemon_pid() {
    local pid
    pid=$(cat "$dir/$1.pid" 2>/dev/null) || return 1
    [[ "$pid" =~ ^[0-9]+$ && "$(cat "/proc/$pid/comm" 2>/dev/null)" == "$1" ]] || return 1
    [[ "$(tr '\0' ' ' <"/proc/$pid/cmdline" 2>/dev/null)" == *"$dir/"* ]] || return 1
    echo "$pid"
}

# SIGTERM to the given daemons of DIR's that run, SIGKILL to those left after 10 s.
stop_daemons() {
    local name pid pids=() alive=()
    for name in "$@"; do
        if pid=$(daemon_pid "$name"); then kill -TERM "$pid" 2>/dev/null && pids+=("$pid") && echo "$me: stopping $name (pid $pid)"; fi
    done
    [[ ${#pids[@]} -gt 0 ]] || return 0
    for _ in $(seq 100); do
        alive=()
        for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive+=("$pid"); done
        [[ ${#alive[@]} -gt 0 ]] || return 0
        sleep 0.1
    done
    kill -KILL "${alive[@]}" 2>/dev/null || true
    echo "$me: pid ${alive[*]} did not stop in 10 s: killed"
}

# SlurmctldPort and SlurmdPort: those of DIR's earlier slurm.conf while nothing listens on them (the
# job steps an earlier start left running know only those), else two random ones below the
# ephemeral range on which nothing listens.
pick_ports() {
    local -A used=()
    local addr state port picked=()
    while read -r _ addr _ state _; do
        [[ "$state" == 0A ]] && used[$((16#${addr##*:}))]=1
    done < <(tail -q -n +2 /proc/net/tcp /proc/net/tcp6 2>/dev/null)
    [[ -f "$dir/slurm.conf" ]] &&
        read -r -a picked < <(awk -F= '$1 == "SlurmctldPort" { c = $2 } $1 == "SlurmdPort" { d = $2 } END { print c, d }' "$dir/slurm.conf")
    if [[ ${#picked[@]} -eq 2 && -z "${used[${picked[0]}]:-}" && -z "${used[${picked[1]}]:-}" ]]; then
        echo "${picked[@]}"
        return
    fi
    picked=()
    while [[ ${#picked[@]} -lt 2 ]]; do
        port=$((20000 + RANDOM % 12000))
        [[ -z "${used[$port]:-}" ]] && used[$port]=1 && picked+=("$port")
    done
    echo "${picked[@]}"
}

missing_commands() {
    local cmd
    for cmd in slurmctld slurmd sbatch munged; do command -v "$cmd" >/dev/null || echo "$cmd"; done | paste -sd ' '
}

ensure_slurm() {
    local missing
    missing=$(missing_commands)
    [[ -n "$missing" ]] || return 0
    if [[ $EUID -ne 0 ]] || ! command -v apt-get >/dev/null; then
        echo "$me: Slurm is not installed (missing: $missing) and cannot be installed here: as root, install the packages $packages (Debian/Ubuntu: apt-get install $packages)" >&2
        exit 3
    fi
    echo "$me: missing $missing: installing $packages"
    # shellcheck disable=SC2086 # the package names are separate words
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $packages ||
        { DEBIAN_FRONTEND=noninteractive apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $packages; } ||
        { echo "$me: apt-get could not install $packages" >&2; exit 3; }
    missing=$(missing_commands)
    [[ -z "$missing" ]] || { echo "$me: $missing still missing after installing $packages" >&2; exit 3; }
}

write_config() {
    local node=$1 ports cpus mb mem
    read -r -a ports < <(pick_ports)
    cpus=$(nproc)
    mb=$(($(awk '/^MemTotal:/ { print $2 }' /proc/meminfo) / 1024))
    mem=$((mb > 2048 ? mb - 1024 : mb * 3 / 4))
    : >"$dir/plugstack.conf"
    cat >"$dir/slurm.conf" <<EOF
# Written by deploy/slurm/local-cluster.sh start $dir: a one-node cluster whose files are all under this directory.
ClusterName=local
SlurmctldHost=$node(127.0.0.1)
SlurmctldPort=${ports[0]}
SlurmdPort=${ports[1]}
SlurmUser=root
AuthType=auth/munge
# socket: this cluster's munged (for auth/munge and the default CredType, cred/munge);
# cred_expire: also how long a requeued job waits before it may start again (120 s by default).
AuthInfo=socket=$dir/munge.socket,cred_expire=10
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
PlugStackConfig=$dir/plugstack.conf
MailProg=/bin/true
# No cgroups (this may be a container) and no accounting.
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
# A job without --mem gets its CPUs' share of the memory, not all of it.
DefMemPerCPU=$((mem / cpus))
SchedulerType=sched/backfill
# Jobs start about 0.5 s after sbatch, an array's next task within 0.7 s of the last one's end
# (with the defaults: 1.5 s and 2 s).
SchedulerParameters=bf_interval=1,sched_interval=1
ReturnToService=2
JobRequeue=1
KillWait=10
MinJobAge=600
# A job that can never run (more CPUs or memory than the node has) is refused at sbatch, not left pending.
EnforcePartLimits=ALL
NodeName=$node NodeAddr=127.0.0.1 CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=debug Nodes=$node Default=YES State=UP MaxTime=INFINITE
EOF
}

# Stops what start started, shows the daemons' logs and fails.
start_failed() {
    local name
    trap - EXIT
    echo "$me: $1" >&2
    for name in munged slurmctld slurmd; do
        [[ -s "$dir/$name.log" ]] && { echo "--- last lines of $dir/$name.log:" >&2; tail -n 15 "$dir/$name.log" >&2; }
    done
    stop_daemons "${daemons[@]}" >&2
    exit 1
}

# Waits up to 10 s for daemon $1 to run (its pid file to name it).
wait_daemon() {
    for _ in $(seq 100); do
        daemon_pid "$1" >/dev/null && return 0
        sleep 0.1
    done
    start_failed "$1 did not start"
}

start() {
    local node name state="" running=()
    ensure_slurm
    [[ $EUID -eq 0 ]] || { echo "$me: start needs root (slurmd runs each job as its user; SlurmUser=root)" >&2; exit 3; }
    mkdir -p "$dir"
    dir=$(cd "$dir" && pwd -P)
    for name in "${daemons[@]}"; do daemon_pid "$name" >/dev/null && running+=("$name"); done
    if [[ ${#running[@]} -eq 3 ]]; then
        echo "$me: the cluster in $dir already runs"
        echo "export SLURM_CONF=$dir/slurm.conf"
        exit 0
    fi
    [[ ${#running[@]} -eq 0 ]] || { echo "$me: only ${running[*]} of the cluster in $dir runs: run '$me stop $dir' first" >&2; exit 1; }
    node=$(hostname -s)
    # Sockets' paths must fit a sockaddr_un (107 bytes): the longest are the job steps',
    # DIR/spool/NODE_JOBID.4294967291, with job ids up to 8 digits.
    [[ $((${#dir} + ${#node})) -le 80 ]] ||
        { echo "$me: DIR's absolute path $dir is too long for the daemons' sockets (its length and the node name's, $node, may add up to 80 characters)" >&2; exit 1; }
    mkdir -p "$dir/state" "$dir/spool"
    if [[ ! -f "$dir/munge.key" ]]; then
        (umask 077 && head -c 1024 /dev/urandom >"$dir/munge.key")
        chmod 0400 "$dir/munge.key"
    fi
    write_config "$node"
    export SLURM_CONF="$dir/slurm.conf"

    trap 'start_failed "start was interrupted or failed"' EXIT
    # --force: munged otherwise refuses a socket directory that not everyone may enter (mktemp -d's).
    munged --force --key-file="$dir/munge.key" --socket="$dir/munge.socket" --pid-file="$dir/munged.pid" \
        --log-file="$dir/munged.log" --seed-file="$dir/munged.seed" </dev/null >>"$dir/munged.log" 2>&1 ||
        start_failed "munged failed to start"
    wait_daemon munged
    slurmctld -f "$SLURM_CONF" </dev/null >>"$dir/slurmctld.log" 2>&1 || start_failed "slurmctld failed to start"
    wait_daemon slurmctld
    slurmd -f "$SLURM_CONF" -N "$node" </dev/null >>"$dir/slurmd.log" 2>&1 || start_failed "slurmd failed to start"
    wait_daemon slurmd
    for _ in $(seq 120); do
        state=$(sinfo -h -o %T 2>/dev/null) || true
        [[ "$state" =~ ^(idle|mixed|allocated|completing)$ ]] && break
        for name in "${daemons[@]}"; do daemon_pid "$name" >/dev/null || start_failed "$name stopped"; done
        sleep 0.5
    done
    # Not idle when jobs of an earlier start of DIR's still run (slurmd takes them back).
    [[ "$state" =~ ^(idle|mixed|allocated|completing)$ ]] || start_failed "node $node is not up after 60 s (sinfo says '${state:-nothing}')"
    trap - EXIT
    echo "export SLURM_CONF=$SLURM_CONF" >"$dir/env.sh"
    echo "$me: cluster up in $dir: node $node, partition debug; to use it:"
    echo "export SLURM_CONF=$SLURM_CONF"
}

stop() {
    local name any="" jobs
    [[ -d "$dir" ]] && dir=$(cd "$dir" && pwd -P)
    for name in "${daemons[@]}"; do daemon_pid "$name" >/dev/null && any=1; done
    [[ -n "$any" ]] || { echo "$me: nothing runs in $dir"; return 0; }
    jobs=$(SLURM_CONF="$dir/slurm.conf" squeue -h -t running,completing -o %i 2>/dev/null | paste -sd ' ') || true
    [[ -z "$jobs" ]] || echo "$me: jobs $jobs still run and go on running without the daemons (scancel them before stop to end them; start $dir again takes them back)"
    stop_daemons slurmd slurmctld
    stop_daemons munged
    echo "$me: stopped; the logs stay in $dir"
}

status() {
    local name pid all=1
    [[ -d "$dir" ]] && dir=$(cd "$dir" && pwd -P)
    for name in munged slurmctld slurmd; do
        if pid=$(daemon_pid "$name"); then echo "$name: runs (pid $pid)"; else echo "$name: not running"; all=""; fi
    done
    if daemon_pid slurmctld >/dev/null; then SLURM_CONF="$dir/slurm.conf" sinfo || true; fi
    [[ -n "$all" ]]
}

"$command"
