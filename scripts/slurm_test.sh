#!/bin/bash
# The sweep's scale-out on a real Slurm cluster: starts a single-node cluster here (munged,
# slurmctld, slurmd with a minimal slurm.conf in a temporary folder; Debian's slurm-wlm and
# munge, installed when missing), runs a small sweep unsharded, then the same sweep through
# scripts/slurm/submit.sh (train job -> 3-task array -> merge job), and checks that the merged
# records and report equal the unsharded run's byte for byte. Needs root (it starts daemons).
#   [AFFORD2ACT=path/to/afford2act] scripts/slurm_test.sh [--record results/sweeps/slurm_test.md]
set -euo pipefail
cd "$(dirname "$0")/.."
record=""
[ "${1:-}" = "--record" ] && record=${2:?--record FILE}
if ! command -v slurmctld >/dev/null || ! command -v munged >/dev/null; then
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurm-wlm munge >/dev/null
fi
# The binary to test (CI passes its test-profile build); default the release build.
export AFFORD2ACT=${AFFORD2ACT:-$PWD/target/release/afford2act}
[ -x "$AFFORD2ACT" ] || cargo build --release
D=$(mktemp -d /tmp/a2a-slurm.XXXXXX)
host=$(hostname -s)
mem=$(slurmd -C | sed -n 's/.*RealMemory=\([0-9]*\).*/\1/p')
cat > "$D/slurm.conf" <<CONF
ClusterName=a2a
SlurmctldHost=$host
SlurmUser=root
AuthType=auth/munge
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_Core
MpiDefault=none
SwitchType=switch/none
JobCompType=jobcomp/none
AccountingStorageType=accounting_storage/none
JobAcctGatherType=jobacct_gather/none
ReturnToService=2
StateSaveLocation=$D/state
SlurmdSpoolDir=$D/spool
SlurmctldPidFile=$D/slurmctld.pid
SlurmdPidFile=$D/slurmd.pid
SlurmctldLogFile=$D/slurmctld.log
SlurmdLogFile=$D/slurmd.log
NodeName=$host CPUs=$(nproc) RealMemory=$mem State=UNKNOWN
PartitionName=a2a Nodes=$host Default=YES MaxTime=INFINITE State=UP
CONF
chmod 755 "$D"
mkdir -p "$D/state" "$D/spool" "$D/munge"
export SLURM_CONF=$D/slurm.conf
stop() {
  [ -f "$D/slurmd.pid" ] && kill "$(cat "$D/slurmd.pid")" 2>/dev/null || true
  [ -f "$D/slurmctld.pid" ] && kill "$(cat "$D/slurmctld.pid")" 2>/dev/null || true
  [ -n "${munge_pid:-}" ] && kill "$munge_pid" 2>/dev/null || true
}
trap stop EXIT
[ -f /etc/munge/munge.key ] || { mungekey --create 2>/dev/null || create-munge-key; }
chown munge:munge "$D/munge" /etc/munge/munge.key
runuser -u munge -- /usr/sbin/munged --socket="$D/munge/munge.socket" --pid-file="$D/munge/munged.pid" --seed-file="$D/munge/munge.seed" --log-file="$D/munge/munged.log"
munge_pid=$(cat "$D/munge/munged.pid")
echo "AuthInfo=socket=$D/munge/munge.socket" >> "$D/slurm.conf"
slurmctld
slurmd
for _ in $(seq 60); do
  sinfo -h -o %T 2>/dev/null | grep -q idle && break
  sleep 1
done
sinfo -h -o "%P %D %T %c" | sed 's/^/sinfo: /'

root=$PWD
sed "s|@ROOT@|$root|g" tests/data/small_sweep.toml.in > "$D/small.toml"
start=$(date +%s)
"$AFFORD2ACT" sweep --spec "$D/small.toml" --out "$D/whole" --models "$D/models" > "$D/whole.log" 2>&1
ids=$(A2A_SLURM_LOGS=$D scripts/slurm/submit.sh "$D/small.toml" 3 --out "$D/sharded" --models "$D/models")
echo "submitted: $ids"
merge=${ids##* }
for _ in $(seq 900); do
  [ -z "$(squeue -h -j "$merge" 2>/dev/null)" ] && break
  sleep 1
done
cat "$D"/slurm-*.out > "$D/jobs.log" 2>/dev/null || true
ok=1
for f in episodes.jsonl sweep.md sweep.csv sweep.json success.svg; do
  if cmp -s "$D/whole/$f" "$D/sharded/$f"; then echo "identical: $f"; else echo "DIFFERENT or missing: $f"; ok=0; fi
done
shards=$(ls "$D/sharded" | grep -c '^episodes.shard-' || true)
echo "shard files: $shards, episodes: $(wc -l < "$D/sharded/episodes.jsonl" 2>/dev/null || echo 0), seconds: $(( $(date +%s) - start ))"
if [ -n "$record" ]; then
  {
    echo "# Slurm scale-out check (\`scripts/slurm_test.sh\`)"
    echo
    echo "Run on $(date -u +%Y-%m-%d), $(sed -n 's/^model name[[:space:]]*: //p' /proc/cpuinfo | head -1) ($(nproc) cores), $(sinfo --version), commit $(git rev-parse --short HEAD)."
    echo "A single-node cluster (munged, slurmctld, slurmd) started by the script; a 1-task sweep (tests/data/small_sweep.toml.in: lift; 3 arms; 2 splits; 3 episodes) run unsharded, then as train job -> 3-task array -> merge job."
    echo
    echo '```'
    sinfo -h -o "%P %D %T %c" | sed 's/^/sinfo: /'
    echo "submitted: $ids"
    for f in episodes.jsonl sweep.md sweep.csv sweep.json success.svg; do cmp -s "$D/whole/$f" "$D/sharded/$f" && echo "identical: $f" || echo "DIFFERENT or missing: $f"; done
    echo "shard files: $shards"
    grep -h -E "episodes run now|policies ready|merging" "$D"/slurm-*.out
    echo '```'
  } > "$record"
fi
[ $ok = 1 ] || { echo "slurm sweep differs from the unsharded run; logs in $D" >&2; tail -20 "$D"/slurmctld.log >&2; exit 1; }
echo "the Slurm-sharded sweep equals the unsharded run"
