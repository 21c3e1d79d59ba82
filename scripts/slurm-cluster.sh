#!/usr/bin/env bash
# A one-machine SLURM cluster from Debian packages (slurm-wlm, munge), private to one folder:
#
#   scripts/slurm-cluster.sh start DIR   install what is missing, start munged, slurmctld, slurmd
#   scripts/slurm-cluster.sh stop DIR    stop the daemons started by `start DIR`
#   scripts/slurm-cluster.sh env DIR     print `export SLURM_CONF=...` for the SLURM commands
#
# This host is both controller and only node. Everything (munge key and socket, slurm.conf,
# state, spool, logs, pid files) lives in DIR, so the cluster leaves the system's munge
# alone and `stop` ends exactly the daemons it started. One link is made outside DIR:
# /etc/slurm/slurm.conf -> DIR/slurm.conf, because snakemake's SLURM job step removes every
# SLURM_* variable (SLURM_CONF too) before its `srun`, which then only finds the default
# path; the link is made only where no slurm.conf exists, and `stop` removes it. Needs root
# (slurmd runs jobs as the submitting user). Job accounting is off: the snakemake SLURM
# executor polls job states with `squeue` (its `status_command` setting), which sees a
# finished job for MinJobAge seconds (set here to 600).
set -euo pipefail

usage() { echo "usage: $0 start|stop|env DIR" >&2; exit 2; }
[ $# -eq 2 ] || usage
action=$1
dir=$(mkdir -p "$2" && cd "$2" && pwd)
conf=$dir/slurm.conf
system_conf=/etc/slurm/slurm.conf
host=$(hostname -s)
ports_file=$dir/ports

wait_for() {  # wait_for SECONDS DESCRIPTION COMMAND...
  local limit=$1 what=$2
  shift 2
  for _ in $(seq $((limit * 5))); do
    if "$@" >/dev/null 2>&1; then return 0; fi
    sleep 0.2
  done
  echo "slurm-cluster: $what did not come up within ${limit}s; logs in $dir/log" >&2
  tail -n 20 "$dir"/log/*.log >&2 || true
  return 1
}

free_port() {  # a TCP port nobody listens on, from $1 upwards
  local port=$1
  while (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; do port=$((port + 1)); done
  echo "$port"
}

stop_pidfile() {
  local file=$1 pid
  [ -f "$file" ] || return 0
  pid=$(cat "$file")
  if [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null; then
    kill "$pid"
    for _ in $(seq 50); do kill -0 "$pid" 2>/dev/null || break; sleep 0.1; done
    kill -0 "$pid" 2>/dev/null && kill -9 "$pid"
  fi
  rm -f "$file"
}

case $action in
  env)
    echo "export SLURM_CONF=$conf"
    ;;
  stop)
    stop_pidfile "$dir/run/slurmd.pid"
    stop_pidfile "$dir/run/slurmctld.pid"
    stop_pidfile "$dir/munge/munged.pid"
    if [ "$(readlink "$system_conf" 2>/dev/null)" = "$conf" ]; then rm -f "$system_conf"; fi
    ;;
  start)
    if [ "$(id -u)" -ne 0 ]; then echo "slurm-cluster: needs root (slurmd runs the jobs)" >&2; exit 1; fi
    bash "$(dirname "$0")/setup-system.sh" slurm-wlm munge
    if ! runuser -u munge -- test -x "$dir"; then
      echo "slurm-cluster: the munge user cannot enter $dir (a parent folder is private); use another folder" >&2
      exit 1
    fi
    "$0" stop "$dir"
    mkdir -p "$dir"/{munge,run,log,state,spool}
    # munge: a fresh key and a socket of our own, owned by the munge user as munged demands
    if [ ! -f "$dir/munge/munge.key" ]; then
      dd if=/dev/urandom of="$dir/munge/munge.key" bs=1024 count=1 status=none
    fi
    chmod 0755 "$dir/munge"
    chmod 0400 "$dir/munge/munge.key"
    chown -R munge:munge "$dir/munge"
    socket=$dir/munge/munge.socket
    runuser -u munge -- /usr/sbin/munged --key-file="$dir/munge/munge.key" --socket="$socket" \
      --pid-file="$dir/munge/munged.pid" --log-file="$dir/munge/munged.log" --seed-file="$dir/munge/munged.seed"
    wait_for 10 munged munge --socket="$socket" -n
    ctld_port=$(free_port 6817)
    slurmd_port=$(free_port $((ctld_port + 1)))
    echo "$ctld_port $slurmd_port" > "$ports_file"
    cpus=$(nproc)
    mem_mb=$(( $(awk '/MemTotal/ {print $2}' /proc/meminfo) / 1024 - 1024 ))
    cat > "$conf" <<EOF
# written by scripts/slurm-cluster.sh: one-machine cluster in $dir
ClusterName=lipsync
SlurmctldHost=$host
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
SlurmUser=root
SlurmdUser=root
AuthType=auth/munge
AuthInfo=socket=$socket
CredType=cred/munge
StateSaveLocation=$dir/state
SlurmdSpoolDir=$dir/spool
SlurmctldPidFile=$dir/run/slurmctld.pid
SlurmdPidFile=$dir/run/slurmd.pid
SlurmctldLogFile=$dir/log/slurmctld.log
SlurmdLogFile=$dir/log/slurmd.log
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
MpiDefault=none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core_Memory
SchedulerType=sched/backfill
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
JobCompType=jobcomp/none
ReturnToService=2
MinJobAge=600
SlurmdTimeout=60
NodeName=$host CPUs=$cpus RealMemory=$mem_mb State=UNKNOWN
PartitionName=main Nodes=$host Default=YES MaxTime=INFINITE State=UP
EOF
    if [ -e "$system_conf" ] && [ "$(readlink "$system_conf")" != "$conf" ]; then
      echo "slurm-cluster: $system_conf exists (another cluster's?); not replacing it" >&2
      exit 1
    fi
    ln -sfn "$conf" "$system_conf"
    export SLURM_CONF=$conf
    /usr/sbin/slurmctld -f "$conf"
    wait_for 20 slurmctld scontrol ping
    /usr/sbin/slurmd -f "$conf"
    wait_for 30 "node $host" bash -c "sinfo -h -N -o %T | grep -qE '^(idle|mixed|allocated)'"
    echo "slurm-cluster: up (controller and node $host, $cpus CPUs, $mem_mb MB); $("$0" env "$dir")"
    ;;
  *)
    usage
    ;;
esac
