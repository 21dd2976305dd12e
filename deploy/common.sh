# Helpers sourced by the deploy/ scripts (not run on its own).
# shellcheck shell=bash

die() {
    echo "$(basename "$0"): $*" >&2
    exit 1
}

need_command() {
    command -v "$1" >/dev/null ||
        die "'$1' is not on PATH; install FEDORA (pip install -e .) and activate its environment, e.g. 'source .venv/bin/activate'"
}

need_file() {  # need_file WHAT PATH
    [[ -f $2 ]] || die "$1 '$2' does not exist"
}

absolute_path() {  # an absolute path, without requiring the file to exist
    if [[ $1 == /* ]]; then
        printf '%s\n' "$1"
    else
        printf '%s/%s\n' "$PWD" "$1"
    fi
}

no_quotes() {  # no_quotes WHAT VALUE: Flower's key='value' config syntax cannot carry quotes
    [[ $2 != *[\'\"]* ]] || die "$1 '$2' must not contain quote characters"
}

# write_connection FLWR_HOME NAME HOST:PORT [CA_CERT]: the SuperLink connection the flwr CLI uses
# (Flower 1.42 keeps connections in $FLWR_HOME/config.toml): TLS trusting CA_CERT, or insecure without one.
write_connection() {
    local home=$1 name=$2 address=$3 security='insecure = true'
    if [[ -n ${4:-} ]]; then
        security="root-certificates = \"$(absolute_path "$4")\""
    fi
    mkdir -p "$home"
    cat >"$home/config.toml.tmp" <<EOF
[superlink]
default = "$name"

[superlink.$name]
address = "$address"
$security
EOF
    mv "$home/config.toml.tmp" "$home/config.toml"
}

# wait_for_port HOST PORT TIMEOUT_S [PID]: until something accepts TCP connections, PID dies, or the time is up.
wait_for_port() {
    local host=$1 port=$2 timeout_s=$3 pid=${4:-} deadline=$((SECONDS + $3))
    while ((SECONDS < deadline)); do
        if [[ -n $pid ]] && ! kill -0 "$pid" 2>/dev/null; then
            echo "$(basename "$0"): the process $pid exited before $host:$port accepted connections" >&2
            return 1
        fi
        if timeout 2 bash -c "exec 3<>/dev/tcp/$host/$port" 2>/dev/null; then
            return 0
        fi
        sleep 0.5
    done
    echo "$(basename "$0"): nothing accepted connections on $host:$port within ${timeout_s} s" >&2
    return 1
}
