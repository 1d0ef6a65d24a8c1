#!/usr/bin/env bash
# A throwaway PostgreSQL 15 server for tests, on 127.0.0.1 at a free port.
#
#   postgres.sh start [DIR]   initialise DIR (default: a new /tmp/physeme-pg.XXXXXX, or
#                             $PHYSEME_PG_DIR), start the server, create the database and
#                             print its URL (postgresql+psycopg://...) as the only line on
#                             stdout; everything else goes to stderr.
#   postgres.sh stop DIR      stop the server started in DIR and delete DIR.
#
# Run as root, the server runs as the `postgres` system user (PostgreSQL refuses root), so
# DIR's parent must be traversable by that user (/tmp is). Trust authentication on the
# loopback only; fsync is off: this server is for tests, never for data you want to keep.
# PG_BINDIR overrides where initdb/pg_ctl/postgres are (default: Debian's PostgreSQL 15).
set -euo pipefail

PG_BINDIR=${PG_BINDIR:-/usr/lib/postgresql/15/bin}
DB_NAME=${PHYSEME_PG_DB:-physeme_test}
DB_USER=physeme

die() { echo "postgres.sh: $*" >&2; exit 1; }

as_owner() {
  # Runs a command as the user that owns the cluster (postgres when we are root).
  if [[ $(id -u) -eq 0 ]]; then
    runuser -u postgres -- "$@"
  else
    "$@"
  fi
}

free_port() {
  python3 - <<'PY'
import socket
with socket.socket() as s:
    s.bind(("127.0.0.1", 0))
    print(s.getsockname()[1])
PY
}

start() {
  local dir=${1:-${PHYSEME_PG_DIR:-}}
  [[ -x $PG_BINDIR/initdb ]] || die "initdb not found in $PG_BINDIR (install postgresql-15 or set PG_BINDIR)"
  if [[ -z $dir ]]; then
    dir=$(mktemp -d /tmp/physeme-pg.XXXXXX)
  else
    mkdir -p "$dir"
    [[ -z $(ls -A "$dir") ]] || die "$dir is not empty"
  fi
  dir=$(cd "$dir" && pwd)
  if [[ $(id -u) -eq 0 ]]; then
    id postgres >/dev/null 2>&1 || die "running as root but there is no 'postgres' user to run the server"
    chown postgres "$dir"
  fi
  chmod 700 "$dir"

  as_owner "$PG_BINDIR/initdb" -D "$dir/data" -U "$DB_USER" --auth=trust -E UTF8 \
    --locale=C.UTF-8 >"$dir/initdb.log" 2>&1 || { cat "$dir/initdb.log" >&2; die "initdb failed"; }

  local port attempt
  for attempt in 1 2 3; do
    port=$(free_port)
    if as_owner "$PG_BINDIR/pg_ctl" -D "$dir/data" -l "$dir/server.log" -w -t 30 \
        -o "-p $port -k $dir -c listen_addresses=127.0.0.1 -c fsync=off \
            -c synchronous_commit=off -c full_page_writes=off -c max_connections=50" \
        start >&2; then
      break
    fi
    # Someone took the port between our probe and the server's bind: try another.
    [[ $attempt -lt 3 ]] || { cat "$dir/server.log" >&2; die "server did not start"; }
  done
  echo "$port" >"$dir/port"

  as_owner "$PG_BINDIR/psql" -X -q -h 127.0.0.1 -p "$port" -U "$DB_USER" -d postgres \
    -c "CREATE DATABASE $DB_NAME" >&2 || die "could not create database $DB_NAME"
  echo "postgres.sh: running in $dir (stop with: $0 stop $dir)" >&2
  echo "postgresql+psycopg://$DB_USER@127.0.0.1:$port/$DB_NAME"
}

stop() {
  local dir=${1:-${PHYSEME_PG_DIR:-}}
  [[ -n $dir ]] || die "usage: $0 stop DIR"
  [[ -d $dir ]] || die "$dir does not exist"
  [[ -f $dir/data/PG_VERSION ]] || die "$dir is not a directory made by '$0 start'"
  if [[ -f $dir/data/postmaster.pid ]]; then
    as_owner "$PG_BINDIR/pg_ctl" -D "$dir/data" -m immediate -w stop >&2 || true
  fi
  rm -rf "$dir"
}

case ${1:-} in
  start) shift; start "$@" ;;
  stop) shift; stop "$@" ;;
  *) echo "usage: $0 start [DIR] | stop DIR" >&2; exit 2 ;;
esac
