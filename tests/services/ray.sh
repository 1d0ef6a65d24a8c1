#!/usr/bin/env bash
# A throwaway Ray cluster on loopback for tests: one head (no CPUs: it only runs the
# driver's control plane) and worker nodes with one CPU each, every node with its own
# temp dir, its own ports and a capped object store.
#
#   ray.sh start DIR [NODES]   start head + NODES worker nodes (default 2) under DIR (must
#                              be empty or missing); print the address (127.0.0.1:PORT) as
#                              the only line on stdout; logs go to DIR/*.log and stderr.
#   ray.sh kill-node DIR I     kill worker node I (1-based) at once, as a machine failure
#                              would: its raylet and every process of that node and their
#                              children (actors, physeme-worker processes), with SIGKILL.
#   ray.sh stop DIR            stop every process of this cluster and delete DIR.
#
# Only processes whose command line names DIR, and their children, are touched (found
# with pgrep, killed by pid), so other Ray clusters on the machine are left alone. Authentication is off
# (RAY_AUTH_MODE=disabled): the cluster listens on 127.0.0.1 only.
# Environment: RAY_BIN (default: the repo's .venv/bin/ray), RAY_OBJECT_STORE_BYTES
# (default 200 MB per node).
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
RAY_BIN=${RAY_BIN:-$root/.venv/bin/ray}
STORE_BYTES=${RAY_OBJECT_STORE_BYTES:-200000000}
export RAY_AUTH_MODE=disabled RAY_USAGE_STATS_ENABLED=0
# Quick failure detection: a dead node is noticed in seconds, not the default 30+ s.
export RAY_health_check_period_ms=${RAY_health_check_period_ms:-1000}
export RAY_health_check_failure_threshold=${RAY_health_check_failure_threshold:-3}
export RAY_health_check_initial_delay_ms=${RAY_health_check_initial_delay_ms:-1000}

die() { echo "ray.sh: $*" >&2; exit 1; }

free_ports() {
  # N distinct free TCP ports on 127.0.0.1 (held open together while probing).
  python3 - "$1" <<'PY'
import socket, sys
socks = []
for _ in range(int(sys.argv[1])):
    s = socket.socket(); s.bind(("127.0.0.1", 0)); socks.append(s)
print(" ".join(str(s.getsockname()[1]) for s in socks))
for s in socks: s.close()
PY
}

cluster_pids() {
  # Every process whose command line mentions DIR (the nodes' temp dirs are inside it).
  pgrep -f -- "$1" | grep -vx "$$" || true
}

start() {
  local dir=${1:?usage: ray.sh start DIR [NODES]} nodes=${2:-2}
  [[ -x $RAY_BIN ]] || die "ray not found at $RAY_BIN (set RAY_BIN)"
  mkdir -p "$dir"
  [[ -z $(ls -A "$dir") ]] || die "$dir is not empty"
  dir=$(cd "$dir" && pwd)
  local ports
  read -r -a ports <<<"$(free_ports 2)"
  local port=${ports[0]}
  echo "$port" >"$dir/port"
  "$RAY_BIN" start --head --node-ip-address 127.0.0.1 --port "$port" \
    --ray-client-server-port "${ports[1]}" \
    --num-cpus 0 --object-store-memory "$STORE_BYTES" --temp-dir "$dir/head" \
    --include-dashboard false --disable-usage-stats \
    --min-worker-port 0 --max-worker-port 0 \
    >"$dir/head.log" 2>&1 || { cat "$dir/head.log" >&2; die "head did not start"; }
  local i
  for ((i = 1; i <= nodes; i++)); do
    read -r -a ports <<<"$(free_ports 6)"
    "$RAY_BIN" start --address "127.0.0.1:$port" --node-ip-address 127.0.0.1 \
      --num-cpus 1 --object-store-memory "$STORE_BYTES" --temp-dir "$dir/node$i" \
      --resources "{\"physeme_test_node_$i\": 1}" \
      --node-manager-port "${ports[0]}" --object-manager-port "${ports[1]}" \
      --dashboard-agent-listen-port "${ports[2]}" --dashboard-agent-grpc-port "${ports[3]}" \
      --metrics-export-port "${ports[4]}" --runtime-env-agent-port "${ports[5]}" \
      --min-worker-port 0 --max-worker-port 0 --disable-usage-stats \
      >"$dir/node$i.log" 2>&1 || { cat "$dir/node$i.log" >&2; die "node $i did not start"; }
  done
  echo "ray.sh: head + $nodes nodes in $dir (stop with: $0 stop $dir)" >&2
  echo "127.0.0.1:$port"
}

descendants() {
  # The given pids and all their descendants (a node's raylet starts its worker
  # processes, which start physeme-worker processes).
  local pid
  for pid in "$@"; do
    echo "$pid"
    # shellcheck disable=SC2046
    descendants $(pgrep -P "$pid" || true)
  done
}

kill_node() {
  local dir=${1:?usage: ray.sh kill-node DIR I} i=${2:?usage: ray.sh kill-node DIR I}
  dir=$(cd "$dir" && pwd)
  [[ -d $dir/node$i ]] || die "no node $i in $dir"
  local pids
  # shellcheck disable=SC2046
  pids=$(descendants $(cluster_pids "$dir/node$i") | sort -u)
  [[ -n $pids ]] || die "node $i in $dir has no processes"
  # shellcheck disable=SC2086
  kill -9 $pids 2>/dev/null || true
  echo "ray.sh: killed node $i (pids $(echo $pids | tr '\n' ' '))" >&2
}

stop() {
  local dir=${1:?usage: ray.sh stop DIR}
  [[ -d $dir ]] || die "$dir does not exist"
  dir=$(cd "$dir" && pwd)
  [[ -f $dir/port ]] || die "$dir is not a directory made by '$0 start'"
  local pids attempt
  for attempt in 1 2 3; do
    # shellcheck disable=SC2046
    pids=$(descendants $(cluster_pids "$dir") | sort -u)
    [[ -n $pids ]] || break
    # shellcheck disable=SC2086
    kill -TERM $pids 2>/dev/null || true
    sleep 1
  done
  # shellcheck disable=SC2046
  pids=$(descendants $(cluster_pids "$dir") | sort -u)
  # shellcheck disable=SC2086
  [[ -z $pids ]] || kill -9 $pids 2>/dev/null || true
  rm -rf "$dir"
}

case ${1:-} in
  start) shift; start "$@" ;;
  kill-node) shift; kill_node "$@" ;;
  stop) shift; stop "$@" ;;
  *) echo "usage: $0 start DIR [NODES] | kill-node DIR I | stop DIR" >&2; exit 2 ;;
esac
