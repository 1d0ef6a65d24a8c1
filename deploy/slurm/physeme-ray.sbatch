#!/usr/bin/env bash
# Physeme's inverse job on a Slurm allocation: a Ray head on the first node (where this
# batch script, and so the driver, runs), one Ray worker on every other node, each
# started with `srun`; then the job loop (deploy/ray/submit_job.py) with one actor per
# CPU of the allocation, against the store in PHYSEME_STORE_URL.
#
#   sbatch --nodes=8 deploy/slurm/physeme-ray.sbatch 42        # solve job 42
#   sbatch --nodes=8 deploy/slurm/physeme-ray.sbatch           # serve every pending job
#
# Environment (export before sbatch, or set in ~/.physeme.env which is sourced):
#   PHYSEME_STORE_URL   postgresql+psycopg://... reachable from the first node (required)
#   PHYSEME_HOME        the checkout with .venv and build/ (default: the submit directory)
#   PHYSEME_RAY_PORT    the head's GCS port (default 6379)
# A cancelled or time-limited allocation (SIGTERM) stops the driver cleanly: running
# shards go back to pending and the next allocation resumes after their last frames.
#SBATCH --job-name=physeme-inverse
#SBATCH --nodes=2
#SBATCH --ntasks-per-node=1
#SBATCH --exclusive
#SBATCH --time=24:00:00
#SBATCH --signal=B:TERM@120
#SBATCH --output=physeme-%j.log
set -euo pipefail

job_id="${1:-}"
home="${PHYSEME_HOME:-${SLURM_SUBMIT_DIR:-$PWD}}"
[[ -f "$HOME/.physeme.env" ]] && source "$HOME/.physeme.env"
: "${PHYSEME_STORE_URL:?set PHYSEME_STORE_URL (the PostgreSQL store) before sbatch}"
export PHYSEME_STORE_URL
port="${PHYSEME_RAY_PORT:-6379}"
# shellcheck source=/dev/null
source "$home/.venv/bin/activate"
export PHYSEME_WORKER_BINARY="$home/build/workers/physeme-worker"
export PHYSEME_WORKER_THREADS=1   # one CPU per actor

mapfile -t nodes < <(scontrol show hostnames "$SLURM_JOB_NODELIST")
head_node="${nodes[0]}"
head_ip="$(srun --nodes=1 --ntasks=1 -w "$head_node" hostname --ip-address | awk '{print $1}')"
address="$head_ip:$port"
cpus="${SLURM_CPUS_ON_NODE:-$(nproc)}"
echo "physeme: Ray head on $head_node ($address), ${#nodes[@]} node(s), $cpus CPUs each"

# The head (its CPUs take actors too: the driver itself needs little).
srun --nodes=1 --ntasks=1 -w "$head_node" \
  ray start --head --node-ip-address="$head_ip" --port="$port" --num-cpus="$cpus" --block &
sleep 10

# One Ray worker on every other node.
others=$(( ${#nodes[@]} - 1 ))
if (( others > 0 )); then
  srun --nodes="$others" --ntasks="$others" --ntasks-per-node=1 --exclude="$head_node" \
    ray start --address="$address" --num-cpus="$cpus" --block &
  sleep 10
fi

workers=$(( ${#nodes[@]} * cpus ))
args=(--workers "$workers")
[[ -n "$job_id" ]] && args+=(--job-id "$job_id")
status=0
python "$home/deploy/ray/submit_job.py" --address "$address" "${args[@]}" &
driver=$!
trap 'kill -TERM "$driver" 2>/dev/null' TERM INT
wait "$driver" || status=$?
# A trapped signal interrupts the first wait: wait for the driver to finish stopping.
if kill -0 "$driver" 2>/dev/null; then wait "$driver" || status=$?; fi
ray stop --force >/dev/null 2>&1 || true
exit "$status"
