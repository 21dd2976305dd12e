#!/usr/bin/env bash
# Start a FEDORA SuperLink on this host: TLS on its one port (Fleet, Control and Runtime APIs),
# SuperNode authentication, a persistent state database, no runtime `uv sync`; then register the
# SuperNodes' public keys and keep running until stopped (SIGINT/SIGTERM stop the SuperLink too).
set -euo pipefail
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"

usage() {
    cat <<EOF
usage: $(basename "$0") --certs DIR [--keys DIR|FILE.pub ...] [--state-dir DIR] [--host HOST] [--port PORT]
                        [--isolation subprocess|process] [-- EXTRA flower-superlink ARGS]

  --certs DIR      holds ca.crt, superlink.crt and superlink.key (from make-certs.sh; ca.key is not needed)
  --keys PATH      SuperNode public keys to register: *.pub files or directories of them (repeatable;
                   default: DIR/public-keys when it exists)
  --state-dir DIR  the state database (state.db) and Flower's working files (default: \$FEDORA_STATE_DIR
                   or ./superlink-state); keep it to keep runs and registered SuperNodes across restarts
  --host HOST      IPv4 address or name to listen on (default: \$SUPERLINK_HOST or 0.0.0.0)
  --port PORT      the SuperLink's one port (default: \$SUPERLINK_PORT or 9091)
  --isolation M    subprocess (default): the SuperLink runs each ServerApp itself; process: a separate
                   flower-superexec connects to this port and runs them
EOF
}

certs=""
keys=()
state_dir=${FEDORA_STATE_DIR:-./superlink-state}
host=${SUPERLINK_HOST:-0.0.0.0}
port=${SUPERLINK_PORT:-9091}
isolation=subprocess
extra=()
while [[ $# -gt 0 ]]; do
    case $1 in
        --certs) certs=${2:?--certs needs a directory}; shift 2 ;;
        --keys) keys+=("${2:?--keys needs a path}"); shift 2 ;;
        --state-dir) state_dir=${2:?--state-dir needs a directory}; shift 2 ;;
        --host) host=${2:?--host needs an address}; shift 2 ;;
        --port) port=${2:?--port needs a number}; shift 2 ;;
        --isolation) isolation=${2:?--isolation needs subprocess or process}; shift 2 ;;
        --) shift; extra=("$@"); break ;;
        -h|--help) usage; exit 0 ;;
        *) echo "$(basename "$0"): unknown argument $1" >&2; usage >&2; exit 2 ;;
    esac
done
[[ -n $certs ]] || { usage >&2; exit 2; }
[[ $isolation == subprocess || $isolation == process ]] || die "--isolation must be subprocess or process, not '$isolation'"
[[ $port =~ ^[0-9]+$ ]] || die "--port must be a number, not '$port'"
for file in ca.crt superlink.crt superlink.key; do
    need_file "certificate file" "$certs/$file"
done
if [[ ${#keys[@]} -eq 0 && -d $certs/public-keys ]]; then
    keys=("$certs/public-keys")
fi
need_command flower-superlink
need_command flwr

certs=$(absolute_path "$certs")
state_dir=$(absolute_path "$state_dir")
mkdir -p "$state_dir"
# The SuperLink's own loopback clients (its ServerApp runtime, the key registration below) dial
# 127.0.0.1 when it listens on all addresses: make-certs.sh always puts 127.0.0.1 in the certificate.
if [[ $host == 0.0.0.0 ]]; then
    local_address=127.0.0.1
else
    local_address=$host
fi

FLWR_HOME=$state_dir/flwr-home flower-superlink \
    --ssl-ca-certfile "$certs/ca.crt" \
    --ssl-certfile "$certs/superlink.crt" \
    --ssl-keyfile "$certs/superlink.key" \
    --enable-supernode-auth \
    --disable-runtime-dependency-installation \
    --database "$state_dir/state.db" \
    --isolation "$isolation" \
    --host "$host" --port "$port" \
    "${extra[@]}" &
superlink_pid=$!
stop_superlink() {
    kill -TERM "$superlink_pid" 2>/dev/null || true
}
trap stop_superlink INT TERM

finish() {  # wait for the SuperLink to exit (a trapped signal interrupts `wait`), then exit with its status
    local status
    while true; do
        status=0
        wait "$superlink_pid" || status=$?
        kill -0 "$superlink_pid" 2>/dev/null || break
    done
    exit "$status"
}

if ! wait_for_port "$local_address" "$port" "${SUPERLINK_START_TIMEOUT:-60}" "$superlink_pid"; then
    stop_superlink
    finish
fi
if [[ ${#keys[@]} -gt 0 ]]; then
    if ! "$(dirname "${BASH_SOURCE[0]}")/register-supernodes.sh" --superlink "$local_address:$port" \
        --ca-cert "$certs/ca.crt" --flwr-home "$state_dir/flwr-admin" "${keys[@]}"; then
        echo "$(basename "$0"): registering SuperNode keys failed; stopping the SuperLink" >&2
        stop_superlink
        wait "$superlink_pid" || true
        exit 1
    fi
else
    echo "$(basename "$0"): no SuperNode keys given, none registered: no SuperNode can join yet" >&2
fi
echo "SuperLink ready on $host:$port (pid $superlink_pid, state $state_dir/state.db)"
finish
