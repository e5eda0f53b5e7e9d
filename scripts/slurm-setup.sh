#!/usr/bin/env bash
# A one-node Slurm (Debian's slurm-wlm 22.05 and munge) for the job-array test: installs
# the packages when missing, writes a minimal slurm.conf for this host (proctrack/linuxproc,
# task/none: no cgroups needed) and starts munged, slurmctld and slurmd as root.
# Exit 0 when `sinfo` shows the node idle; any other exit means "no Slurm here" and the
# test that needs it is skipped with the reason this script printed.
set -u
log() { echo "slurm-setup: $*" >&2; }
if [ "$(id -u)" != 0 ]; then log "needs root (to install and start the daemons)"; exit 3; fi
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  export DEBIAN_FRONTEND=noninteractive
  if ! timeout 600 apt-get install -y -q slurm-wlm munge >/tmp/slurm-apt.log 2>&1; then
    timeout 600 apt-get update -q >/tmp/slurm-apt.log 2>&1 || true
    if ! timeout 600 apt-get install -y -q slurm-wlm munge >>/tmp/slurm-apt.log 2>&1; then
      log "cannot install slurm-wlm and munge (see /tmp/slurm-apt.log)"; exit 4
    fi
  fi
fi
host=$(hostname -s)
cpus=$(nproc)
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge /etc/munge /var/lib/munge /var/log/munge
cat >/etc/slurm/slurm.conf <<CONF
ClusterName=trajbench-ci
SlurmctldHost=$host
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
SchedulerType=sched/backfill
MpiDefault=none
ReturnToService=2
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
NodeName=$host CPUs=$cpus State=UNKNOWN
PartitionName=ci Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
if [ ! -s /etc/munge/munge.key ]; then
  dd if=/dev/urandom of=/etc/munge/munge.key bs=1024 count=1 status=none
fi
chown -R munge:munge /etc/munge /run/munge /var/lib/munge /var/log/munge 2>/dev/null || true
chmod 400 /etc/munge/munge.key
chmod 700 /etc/munge
pgrep -x munged >/dev/null || runuser -u munge -- munged --force || munged --force || { log "munged does not start"; exit 5; }
pgrep -x slurmctld >/dev/null || slurmctld || { log "slurmctld does not start (see /var/log/slurm/slurmctld.log)"; exit 6; }
pgrep -x slurmd >/dev/null || slurmd || { log "slurmd does not start (see /var/log/slurm/slurmd.log)"; exit 7; }
for _ in $(seq 1 60); do
  if sinfo -h -o '%t' 2>/dev/null | grep -qE '^(idle|mix|alloc)'; then
    log "one-node Slurm up on $host ($cpus CPUs)"; exit 0
  fi
  scontrol update nodename="$host" state=resume >/dev/null 2>&1 || true
  sleep 1
done
log "the node never became idle: $(sinfo -h 2>&1 | head -1)"
exit 8
