#!/usr/bin/env bash
# A single-node Slurm on this machine, for tests/slurm.rs: munge, slurmctld and
# slurmd (Debian's slurm-wlm and munge), one node with this machine's CPUs and
# memory, state under $SLURM_LOCAL (default /tmp/sppkit-slurm).
#   bench/slurm-local.sh start   # writes $SLURM_LOCAL/slurm.conf; export SLURM_CONF to use it
#   bench/slurm-local.sh stop
# Needs root (the daemons run as root, as in a container). Installing the
# packages is .ci/run's job: apt-get install slurm-wlm munge.
set -euo pipefail
state=${SLURM_LOCAL:-/tmp/sppkit-slurm}
conf=$state/slurm.conf

stop() {
    for pid in "$state"/slurmd.pid "$state"/slurmctld.pid; do
        [ -f "$pid" ] && kill "$(cat "$pid")" 2>/dev/null || true
    done
    return 0
}

case "${1:-}" in
start)
    stop
    mkdir -p "$state"/{save,spool,log}
    cpus=$(nproc)
    memory=$(awk '/MemTotal/ {print int($2 / 1024 * 0.8)}' /proc/meminfo)
    cat >"$conf" <<EOF
ClusterName=sppkit-test
SlurmctldHost=localhost
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
StateSaveLocation=$state/save
SlurmdSpoolDir=$state/spool
SlurmctldPidFile=$state/slurmctld.pid
SlurmdPidFile=$state/slurmd.pid
SlurmctldLogFile=$state/log/slurmctld.log
SlurmdLogFile=$state/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
JobAcctGatherType=jobacct_gather/none
SchedulerType=sched/backfill
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
ReturnToService=2
MpiDefault=none
NodeName=localhost CPUs=$cpus RealMemory=$memory State=UNKNOWN
PartitionName=cpu Nodes=localhost Default=YES MaxTime=INFINITE State=UP
EOF
    mkdir -p /run/munge /var/lib/munge /var/log/munge
    chown -R munge:munge /run/munge /var/lib/munge /var/log/munge /etc/munge 2>/dev/null || true
    [ -f /etc/munge/munge.key ] || /usr/sbin/mungekey --create 2>/dev/null || /usr/sbin/create-munge-key
    pgrep -x munged >/dev/null || runuser -u munge -- /usr/sbin/munged
    export SLURM_CONF=$conf
    /usr/sbin/slurmctld
    /usr/sbin/slurmd
    for _ in $(seq 30); do
        sinfo --noheader --states=idle 2>/dev/null | grep -q idle && { echo "Slurm is up: export SLURM_CONF=$conf"; exit 0; }
        sleep 1
    done
    echo "Slurm did not come up; see $state/log/" >&2
    exit 1
    ;;
stop)
    stop
    ;;
*)
    echo "usage: $0 start|stop" >&2
    exit 2
    ;;
esac
