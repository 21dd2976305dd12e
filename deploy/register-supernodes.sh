#!/usr/bin/env bash
# Register SuperNode public keys with a SuperLink that runs with --enable-supernode-auth.
# Flower 1.42 admits only SuperNodes whose public key was registered through the Control API
# (`flwr supernode register`); a key that is already registered is reported and skipped, so this
# can be re-run whenever a SuperNode is added.
set -euo pipefail
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"

usage() {
    cat <<EOF
usage: $(basename "$0") --superlink HOST:PORT --ca-cert FILE [--flwr-home DIR] [--wait SECONDS] KEY.pub|DIR ...

  --superlink HOST:PORT  the SuperLink (its Control API shares the one port with the Fleet API)
  --ca-cert FILE         the CA certificate that signed the SuperLink's certificate
  --flwr-home DIR        where to keep the flwr CLI connection (default: \$FLWR_HOME or ./flwr-admin)
  --wait SECONDS         first wait up to SECONDS for the SuperLink to accept connections (default 0)
  KEY.pub | DIR          public keys (OpenSSH ECDSA) or directories of *.pub files; each SuperNode is
                         named after its file (client-000.pub -> client-000)
EOF
}

superlink=""
ca_cert=""
flwr_home=${FLWR_HOME:-./flwr-admin}
wait_s=0
keys=()
while [[ $# -gt 0 ]]; do
    case $1 in
        --superlink) superlink=${2:?--superlink needs HOST:PORT}; shift 2 ;;
        --ca-cert) ca_cert=${2:?--ca-cert needs a file}; shift 2 ;;
        --flwr-home) flwr_home=${2:?--flwr-home needs a directory}; shift 2 ;;
        --wait) wait_s=${2:?--wait needs a number of seconds}; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        -*) echo "$(basename "$0"): unknown option $1" >&2; usage >&2; exit 2 ;;
        *) keys+=("$1"); shift ;;
    esac
done
[[ -n $superlink && -n $ca_cert && ${#keys[@]} -gt 0 ]] || { usage >&2; exit 2; }
[[ $superlink == *:* ]] || die "--superlink must be HOST:PORT, not '$superlink'"
[[ $wait_s =~ ^[0-9]+$ ]] || die "--wait must be a whole number of seconds, not '$wait_s'"
need_file "CA certificate" "$ca_cert"
need_command flwr

public_keys=()
for key in "${keys[@]}"; do
    if [[ -d $key ]]; then
        shopt -s nullglob
        found=("$key"/*.pub)
        shopt -u nullglob
        [[ ${#found[@]} -gt 0 ]] || die "no *.pub files in $key"
        public_keys+=("${found[@]}")
    else
        need_file "public key" "$key"
        public_keys+=("$key")
    fi
done

if ((wait_s > 0)); then
    wait_for_port "${superlink%:*}" "${superlink##*:}" "$wait_s" || exit 1
fi
flwr_home=$(absolute_path "$flwr_home")
write_connection "$flwr_home" fedora-admin "$superlink" "$ca_cert"
for key in "${public_keys[@]}"; do
    name=$(basename "$key" .pub)
    if output=$(FLWR_HOME=$flwr_home flwr supernode register "$key" fedora-admin --name "$name" 2>&1); then
        echo "registered $name: ${output##*SuperNode }"
    elif [[ $output == *"Public key already in use"* ]]; then
        echo "$name is already registered"
    else
        printf '%s\n' "$output" >&2
        die "could not register $key with $superlink"
    fi
done
