#!/usr/bin/env bash
# A one-node Slurm cluster on this machine, for trying the job scripts and for the test
# `tests/slurm.rs`: munged (as user munge), slurmctld and slurmd (as root), no systemd.
#
#   scripts/slurm/cluster.sh start DIR   # writes DIR/slurm.conf, starts the daemons, waits until
#                                        # the node is idle; then: export SLURM_CONF=DIR/slurm.conf
#   scripts/slurm/cluster.sh stop DIR    # stops them
#
# Needs Debian's slurmctld, slurmd, slurm-client and munge (apt-get install -y slurmctld slurmd
# slurm-client munge), and root.
set -euo pipefail
cmd=${1:?usage: cluster.sh start|stop DIR}
dir=$(mkdir -p "${2:?usage: cluster.sh start|stop DIR}" && cd "$2" && pwd)

# Wait (up to 10 s) until no process is named $1.
gone() {
  for _ in $(seq 1 100); do pgrep -x "$1" >/dev/null || return 0; sleep 0.1; done
  return 1
}

stop() {
  for p in slurmd slurmctld; do
    [ -f "$dir/$p.pid" ] && kill "$(cat "$dir/$p.pid")" 2>/dev/null || true
  done
  # Also any daemon of this configuration whose pid file was never written.
  pkill -f -- "-f $dir/slurm.conf" 2>/dev/null || true
  gone slurmd || true
  gone slurmctld || true
}

if [ "$cmd" = stop ]; then
  stop
  # munged too, if this script started it.
  if [ -f "$dir/munged.started" ]; then
    pkill -x munged || true
    gone munged || true
    rm -f "$dir/munged.started"
  fi
  exit 0
fi
[ "$cmd" = start ] || { echo "cluster.sh: unknown command $cmd (start, stop)" >&2; exit 2; }

host=$(hostname -s)
cpus=$(nproc)
mkdir -p "$dir/state" "$dir/spool" /run/munge
chown munge:munge /run/munge
if ! pgrep -x munged >/dev/null; then
  runuser -u munge -- /usr/sbin/munged --force
  touch "$dir/munged.started"
fi
cat > "$dir/slurm.conf" <<CONF
ClusterName=smc
SlurmctldHost=$host(127.0.0.1)
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
CredType=cred/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/slurmctld.pid
SlurmdPidFile=$dir/slurmd.pid
SlurmctldLogFile=$dir/slurmctld.log
SlurmdLogFile=$dir/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
MpiDefault=none
ReturnToService=2
SchedulerType=sched/builtin
JobCompType=jobcomp/none
AccountingStorageType=accounting_storage/none
SlurmctldTimeout=30
SlurmdTimeout=30
NodeName=$host NodeAddr=127.0.0.1 CPUs=$cpus State=UNKNOWN
PartitionName=main Nodes=ALL Default=YES MaxTime=INFINITE State=UP
CONF
export SLURM_CONF=$dir/slurm.conf
stop
/usr/sbin/slurmctld -f "$SLURM_CONF"
/usr/sbin/slurmd -f "$SLURM_CONF"
for _ in $(seq 1 60); do
  if sinfo -h -o %t 2>/dev/null | grep -q idle; then exit 0; fi
  sleep 0.5
done
echo "cluster.sh: the node did not come up; see $dir/slurmctld.log and $dir/slurmd.log" >&2
exit 1
