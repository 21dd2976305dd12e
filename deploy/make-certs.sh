#!/usr/bin/env bash
# Make what a FEDORA federation needs for TLS and SuperNode authentication:
#   OUT/ca.crt, OUT/ca.key              a private certificate authority (keep ca.key offline)
#   OUT/superlink.crt, superlink.key    the SuperLink's TLS certificate, signed by the CA
#   OUT/supernodes/NAME.key             one ECDSA P-384 private key per SuperNode (OpenSSH format, as
#                                       flower-supernode --auth-supernode-private-key expects)
#   OUT/public-keys/NAME.pub            its public key (OpenSSH format), what the SuperLink registers
#                                       (flwr supernode register)
#   OUT/superexec/NAME.secret           the secret that SuperNode's ClientApp runtime API requires of the
#                                       flower-superexec running its ClientApp (--superexec-auth-secret-file)
# Re-running keeps what exists (so it can add SuperNodes later); --renew-server reissues the
# SuperLink certificate, e.g. after changing SUPERLINK_SANS.
set -euo pipefail

usage() {
    cat <<EOF
usage: $(basename "$0") [--out DIR] [--clients N] [--sans SANS] [--days N] [--renew-server] [NAME ...]

  --out DIR       where to write everything (default: \$FEDORA_CERTS_DIR or ./certs)
  --clients N     make keys for client-000 .. client-(N-1) (default 2; ignored when NAMEs are given)
  --sans SANS     the SuperLink's subjectAltNames, comma separated, e.g. "DNS:superlink,IP:10.0.0.1"
                  (default: \$SUPERLINK_SANS or "DNS:superlink"); DNS:localhost and IP:127.0.0.1 are
                  always added because the SuperLink's own ServerApp runtime connects over loopback
  --days N        certificate lifetime (default: \$CERT_DAYS or 365)
  --renew-server  reissue superlink.crt even if it exists
  NAME ...        SuperNode key names (default: client-000 ...); use the names given to
                  start-supernode.sh --name so the keys and the ClientApps' client-name agree
EOF
}

out_dir=${FEDORA_CERTS_DIR:-./certs}
clients=2
sans=${SUPERLINK_SANS:-DNS:superlink}
days=${CERT_DAYS:-365}
renew_server=0
names=()
while [[ $# -gt 0 ]]; do
    case $1 in
        --out) out_dir=${2:?--out needs a directory}; shift 2 ;;
        --clients) clients=${2:?--clients needs a number}; shift 2 ;;
        --sans) sans=${2:?--sans needs a value}; shift 2 ;;
        --days) days=${2:?--days needs a number}; shift 2 ;;
        --renew-server) renew_server=1; shift ;;
        -h|--help) usage; exit 0 ;;
        -*) echo "$(basename "$0"): unknown option $1" >&2; usage >&2; exit 2 ;;
        *) names+=("$1"); shift ;;
    esac
done
if ! [[ $clients =~ ^[0-9]+$ ]]; then
    echo "$(basename "$0"): --clients must be a non-negative integer, got '$clients'" >&2
    exit 2
fi
if [[ ${#names[@]} -eq 0 ]]; then
    for ((index = 0; index < clients; index++)); do
        names+=("$(printf 'client-%03d' "$index")")
    done
fi
for tool in openssl ssh-keygen; do
    command -v "$tool" >/dev/null || { echo "$(basename "$0"): $tool is required (apt install openssl openssh-client)" >&2; exit 1; }
done
for san in ${sans//,/ }; do
    if ! [[ $san =~ ^(DNS|IP):[^[:space:]]+$ ]]; then
        echo "$(basename "$0"): SAN '$san' is not DNS:name or IP:address" >&2
        exit 2
    fi
done

umask 077
mkdir -p "$out_dir/supernodes" "$out_dir/public-keys" "$out_dir/superexec"
work=$(mktemp -d "$out_dir/.make-certs.XXXXXX")
trap 'rm -rf "$work"' EXIT

# The certificate authority (made once: every SuperLink certificate and CA bundle depends on it).
if [[ ! -f $out_dir/ca.key || ! -f $out_dir/ca.crt ]]; then
    openssl req -x509 -new -newkey ec -pkeyopt ec_paramgen_curve:P-384 -nodes -sha384 -days "$days" \
        -subj "/CN=FEDORA federation CA" \
        -addext "basicConstraints=critical,CA:TRUE" \
        -addext "keyUsage=critical,keyCertSign,cRLSign" \
        -keyout "$work/ca.key" -out "$work/ca.crt" 2>/dev/null
    mv "$work/ca.key" "$out_dir/ca.key"
    mv "$work/ca.crt" "$out_dir/ca.crt"
    echo "made CA $out_dir/ca.crt"
fi
chmod 644 "$out_dir/ca.crt"

# The SuperLink's server certificate: its names must include every address clients dial.
if [[ $renew_server -eq 1 || ! -f $out_dir/superlink.crt || ! -f $out_dir/superlink.key ]]; then
    all_sans="$sans,DNS:localhost,IP:127.0.0.1"
    cat >"$work/superlink.ext" <<EOF
basicConstraints=critical,CA:FALSE
keyUsage=critical,digitalSignature
extendedKeyUsage=serverAuth
subjectKeyIdentifier=hash
authorityKeyIdentifier=keyid,issuer
subjectAltName=$all_sans
EOF
    openssl req -new -newkey ec -pkeyopt ec_paramgen_curve:P-384 -nodes -sha384 \
        -subj "/CN=FEDORA SuperLink" -keyout "$work/superlink.key" -out "$work/superlink.csr" 2>/dev/null
    openssl x509 -req -in "$work/superlink.csr" -CA "$out_dir/ca.crt" -CAkey "$out_dir/ca.key" \
        -CAcreateserial -CAserial "$work/ca.srl" -days "$days" -sha384 -extfile "$work/superlink.ext" \
        -out "$work/superlink.crt" 2>/dev/null
    openssl verify -CAfile "$out_dir/ca.crt" "$work/superlink.crt" >/dev/null
    mv "$work/superlink.key" "$out_dir/superlink.key"
    mv "$work/superlink.crt" "$out_dir/superlink.crt"
    chmod 644 "$out_dir/superlink.crt"
    echo "made SuperLink certificate $out_dir/superlink.crt for $all_sans"
fi

# One authentication key pair per SuperNode; the SuperLink operator registers the .pub files.
for name in "${names[@]}"; do
    if ! [[ $name =~ ^[A-Za-z0-9][A-Za-z0-9._-]*$ ]]; then
        echo "$(basename "$0"): SuperNode name '$name' may use only letters, digits, '.', '_' and '-'" >&2
        exit 2
    fi
    key=$out_dir/supernodes/$name.key
    public_key=$out_dir/public-keys/$name.pub
    secret=$out_dir/superexec/$name.secret
    if [[ ! -s $secret ]]; then
        (umask 077 && openssl rand -hex 32 | tr -d '\n' > "$secret")
        echo "made SuperExec secret $secret"
    fi
    if [[ -f $key && -f $public_key ]]; then
        continue
    fi
    ssh-keygen -q -t ecdsa -b 384 -N "" -C "$name" -f "$work/$name.key"
    mv "$work/$name.key.pub" "$public_key"
    mv "$work/$name.key" "$key"
    chmod 644 "$public_key"
    echo "made SuperNode key $key and its public key $public_key"
done
