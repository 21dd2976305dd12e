#!/usr/bin/env bash
# Start one FEDORA SuperNode on a client host: it dials the SuperLink over TLS, authenticates with
# its private key, and tells its ClientApp where this host's private dataset lives (node-config
# dataset-path / client-name / state-dir). The data never leaves this host.
set -euo pipefail
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"

usage() {
    cat <<EOF
usage: $(basename "$0") --superlink HOST:PORT --ca-cert FILE --key FILE --dataset FILE.npz
                        [--name NAME] [--state-dir DIR] [--runtime-port PORT]
                        [--isolation subprocess|process] [--runtime-host HOST] [--superexec-secret FILE]
                        [-- EXTRA flower-supernode ARGS]

  --superlink HOST:PORT  the SuperLink; HOST must be one of the names in its certificate
  --ca-cert FILE         the CA certificate that signed the SuperLink's certificate (ca.crt)
  --key FILE             this SuperNode's private key (make-certs.sh: supernodes/NAME.key); its .pub
                         must be registered on the SuperLink, otherwise the SuperLink refuses it
  --dataset FILE.npz     this client's offline dataset
  --name NAME            the client's name in the run's metrics (default: the key's file name, e.g. client-000)
  --state-dir DIR        keeps this client's FEDORA state across restarts (default: \$FEDORA_SUPERNODE_STATE
                         or ./supernode-state/NAME)
  --runtime-port PORT    the port of the ClientApp runtime API (default 9094)
  --runtime-host HOST    where that API listens (default 127.0.0.1: only this host's own processes reach it)
  --isolation M          subprocess (default): the SuperNode runs the ClientApp itself; process: a separate
                         flower-superexec connects to the runtime API and runs it, authenticated by a secret
  --superexec-secret F   with --isolation process: the secret the SuperExec must present (default: STATE_DIR/
                         superexec.secret, made on first use, mode 600); give the same file to flower-superexec
                         --superexec-auth-secret-file. Without it anyone reaching the API could pose as the ClientApp
EOF
}

superlink=""
ca_cert=""
key=""
dataset=""
name=""
state_dir=""
runtime_port=9094
runtime_host=127.0.0.1
isolation=subprocess
secret=""
extra=()
while [[ $# -gt 0 ]]; do
    case $1 in
        --superlink) superlink=${2:?--superlink needs HOST:PORT}; shift 2 ;;
        --ca-cert) ca_cert=${2:?--ca-cert needs a file}; shift 2 ;;
        --key) key=${2:?--key needs a file}; shift 2 ;;
        --dataset) dataset=${2:?--dataset needs a file}; shift 2 ;;
        --name) name=${2:?--name needs a value}; shift 2 ;;
        --state-dir) state_dir=${2:?--state-dir needs a directory}; shift 2 ;;
        --runtime-port) runtime_port=${2:?--runtime-port needs a number}; shift 2 ;;
        --isolation) isolation=${2:?--isolation needs subprocess or process}; shift 2 ;;
        --runtime-host) runtime_host=${2:?--runtime-host needs an address}; shift 2 ;;
        --superexec-secret) secret=${2:?--superexec-secret needs a file}; shift 2 ;;
        --) shift; extra=("$@"); break ;;
        -h|--help) usage; exit 0 ;;
        *) echo "$(basename "$0"): unknown argument $1" >&2; usage >&2; exit 2 ;;
    esac
done
[[ -n $superlink && -n $ca_cert && -n $key && -n $dataset ]] || { usage >&2; exit 2; }
[[ $superlink == *:* ]] || die "--superlink must be HOST:PORT, not '$superlink'"
[[ $isolation == subprocess || $isolation == process ]] || die "--isolation must be subprocess or process, not '$isolation'"
need_file "CA certificate" "$ca_cert"
need_file "SuperNode private key" "$key"
need_file "dataset" "$dataset"
need_command flower-supernode

name=${name:-$(basename "$key" .key)}
state_dir=$(absolute_path "${state_dir:-${FEDORA_SUPERNODE_STATE:-./supernode-state/$name}}")
dataset=$(absolute_path "$dataset")
for value in "$name" "$state_dir" "$dataset"; do
    no_quotes "node-config value" "$value"
done
mkdir -p "$state_dir"
auth=()
if [[ $isolation == process ]]; then
    secret=$(absolute_path "${secret:-$state_dir/superexec.secret}")
    if [[ ! -s $secret ]]; then
        need_command openssl
        (umask 077 && openssl rand -hex 32 | tr -d '\n' > "$secret")
        echo "made the SuperExec secret $secret: pass it to flower-superexec --superexec-auth-secret-file"
    fi
    auth=(--superexec-auth-secret-file "$secret")
fi

echo "SuperNode $name -> $superlink (dataset $dataset, state $state_dir)"
FLWR_HOME=$state_dir/flwr-home exec flower-supernode \
    --superlink "$superlink" \
    --root-certificates "$(absolute_path "$ca_cert")" \
    --auth-supernode-private-key "$(absolute_path "$key")" \
    --isolation "$isolation" \
    --host "$runtime_host" --port "$runtime_port" "${auth[@]}" \
    --node-config "dataset-path='$dataset' client-name='$name' state-dir='$state_dir'" \
    "${extra[@]}"
