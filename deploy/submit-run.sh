#!/usr/bin/env bash
# Submit a FEDORA run to a SuperLink over TLS and stream its logs (`flwr run` with a connection
# that trusts the federation's CA). The ServerApp reads --config and writes --run-dir on the
# SuperLink side, so both are paths as the ServerApp sees them. While streaming, the exit status is
# the run's: 0 only if Flower records it as finished:completed (`flwr run --stream` itself exits 0
# whatever becomes of the run).
set -euo pipefail
# shellcheck source-path=SCRIPTDIR source=common.sh
source "$(dirname "${BASH_SOURCE[0]}")/common.sh"

usage() {
    cat <<EOF
usage: $(basename "$0") --superlink HOST:PORT (--ca-cert FILE | --insecure) --config FILE.yaml [--run-dir DIR]
                        [--overrides "key=value;key=value"] [--app DIR] [--flwr-home DIR] [--wait SECONDS]
                        [--no-stream]

  --superlink HOST:PORT  the SuperLink; HOST must be one of the names in its certificate
  --ca-cert FILE         the CA certificate that signed the SuperLink's certificate (ca.crt)
  --insecure             no TLS: only for the insecure docker/compose.yml on one machine
  --config FILE.yaml     an experiment YAML, by its absolute path on the ServerApp's host
  --run-dir DIR          where the ServerApp writes the run (absolute, on its host; default: a new
                         directory under the config's output_dir); a run-dir with a checkpoint resumes
  --overrides "k=v;..."  experiment fields to override, separated by ';'
  --app DIR              the Flower app to ship (default: this repository)
  --flwr-home DIR        where to keep the flwr CLI connection (default: \$FEDORA_FLWR_HOME or ./flwr-submit)
  --wait SECONDS         first wait up to SECONDS for the SuperLink to accept connections (default 0;
                         a SuperLink container just started takes 15-25 s)
  --no-stream            return after submitting instead of streaming the run's logs until it ends
                         (the exit status then says only whether the run was accepted)
EOF
}

superlink=""
ca_cert=""
insecure=0
config=""
run_dir=""
overrides=""
app=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
flwr_home=${FEDORA_FLWR_HOME:-./flwr-submit}
wait_s=0
stream=(--stream)
while [[ $# -gt 0 ]]; do
    case $1 in
        --superlink) superlink=${2:?--superlink needs HOST:PORT}; shift 2 ;;
        --ca-cert) ca_cert=${2:?--ca-cert needs a file}; shift 2 ;;
        --insecure) insecure=1; shift ;;
        --config) config=${2:?--config needs a file}; shift 2 ;;
        --run-dir) run_dir=${2:?--run-dir needs a directory}; shift 2 ;;
        --overrides) overrides=${2?--overrides needs a value}; shift 2 ;;
        --app) app=${2:?--app needs a directory}; shift 2 ;;
        --flwr-home) flwr_home=${2:?--flwr-home needs a directory}; shift 2 ;;
        --wait) wait_s=${2:?--wait needs a number of seconds}; shift 2 ;;
        --no-stream) stream=(); shift ;;
        -h|--help) usage; exit 0 ;;
        *) echo "$(basename "$0"): unknown argument $1" >&2; usage >&2; exit 2 ;;
    esac
done
[[ -n $superlink && -n $config && ( -n $ca_cert || $insecure -eq 1 ) ]] || { usage >&2; exit 2; }
[[ -z $ca_cert || $insecure -eq 0 ]] || die "give either --ca-cert or --insecure, not both"
[[ $superlink == *:* ]] || die "--superlink must be HOST:PORT, not '$superlink'"
[[ $wait_s =~ ^[0-9]+$ ]] || die "--wait must be a whole number of seconds, not '$wait_s'"
[[ $insecure -eq 1 ]] || need_file "CA certificate" "$ca_cert"
need_file "app manifest" "$app/pyproject.toml"
need_command flwr
[[ $config == /* ]] || die "--config must be an absolute path (the ServerApp reads it on its own host), not '$config'"
[[ -z $run_dir || $run_dir == /* ]] || die "--run-dir must be an absolute path on the ServerApp's host, not '$run_dir'"
for value in "$config" "$run_dir" "$overrides"; do
    no_quotes "run-config value" "$value"
done

if ((wait_s > 0)); then
    wait_for_port "${superlink%:*}" "${superlink##*:}" "$wait_s" || exit 1
fi
flwr_home=$(absolute_path "$flwr_home")
write_connection "$flwr_home" fedora "$superlink" "$ca_cert"  # no CA certificate: insecure = true
run_config="config-file='$config'"
[[ -z $run_dir ]] || run_config+=" run-dir='$run_dir'"
[[ -z $overrides ]] || run_config+=" overrides='$overrides'"
output=$(mktemp)
trap 'rm -f "$output"' EXIT
FLWR_HOME=$flwr_home flwr run "$app" fedora "${stream[@]}" --run-config "$run_config" | tee "$output"
run_id=$(sed -n 's/.*Successfully started run \([0-9][0-9]*\).*/\1/p' "$output" | head -n 1)
[[ -n $run_id ]] || die "flwr run printed no run id: the SuperLink at $superlink did not accept the run"
((${#stream[@]} > 0)) || exit 0
status=$(FLWR_HOME=$flwr_home flwr ls fedora --run-id "$run_id" --format json |
    sed -n 's/.*"status": *"\([^"]*\)".*/\1/p' | head -n 1)
[[ $status == finished:completed ]] || die "run $run_id ended as '${status:-unknown}', not finished:completed (flwr ls fedora --run-id $run_id)"
echo "run $run_id finished:completed"
