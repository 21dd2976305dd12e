#!/usr/bin/env bash
# make compose-smoke: build the image and run the compose federation on a real Docker engine.
#   1. a private dockerd (its own data root, exec root, socket, bridge; no iptables or forwarding
#      changes on the host), installing Debian's docker.io and debootstrap when missing (as root);
#   2. the base image: PYTHON_IMAGE of docker/.env if it is here or can be pulled, else a minimal
#      Debian with Python made by debootstrap and imported (Python of the same minor version);
#   3. the image, with the classic builder, from a copy of this checkout holding real keys,
#      certificates and volumes, with every Python package from a local wheelhouse (pip wheel
#      of docker/requirements.lock and torch) on the private bridge; then a check that no key,
#      certificate, .env, .git or volume went into the image;
#   4. compose.yml: a 2-round insecure run, its summary and metrics checked;
#   5. compose.yml + compose-tls.yml (certificates from deploy/make-certs.sh, SuperNode keys
#      registered): after round 1 one SuperNode's process is killed as a crash would; the run must
#      finish, naming that client as dropped in round 2 unless it was back within the round's
#      timeout, Docker's restart policy must bring it back, and it must take part in the next run;
#   6. down -v, then it stops what it started (by pid) and removes its bridge and work directory.
# The engine's data (base image, build cache) and the wheelhouse stay between runs, so a second run
# is fast. Exit 77 with one line when a Docker engine cannot run here at all (the test skips on it).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
repo=$PWD
me=$(basename "$0")

state=${FEDORA_SMOKE_STATE:-/var/lib/fedora-docker}  # the private engine's data root (kept)
wheelhouse=${FEDORA_WHEELHOUSE:-/var/cache/fedora-wheelhouse}  # kept
run_root=/run/fedora-docker
bridge=fedora-dkr0
bridge_cidr=172.30.199.1/24  # the private engine's default bridge; compose networks come from the pool
address_pool=172.30.200.0/21
gateway=${bridge_cidr%/*}
index_port=38080
python=${PYTHON:-.venv/bin/python}
[[ $python == /* ]] || python=$repo/$python  # not resolved: a venv's python is a symlink
export DOCKER_HOST=unix://$run_root/docker.sock
# The committed configuration is what is tested: no setting from this shell overrides docker/.env.
for name in $(compgen -e); do
    case $name in
        FEDORA_* | COMPOSE_* | DOCKER_BUILDKIT | DOCKER_CONFIG | DOCKER_CONTEXT | FLWR_VERSION | TORCH_VERSION) unset "$name" ;;
    esac
done

BUILD_S=900
ENGINE_READY_S=60
ENGINE_STOP_S=60
RUN_S=420
REACTIVATE_S=240
TINY_RUN=(task=pendulum rounds=2 local_epochs=1 transitions_per_client=300 eval_episodes=1 final_eval_episodes=1
          "client_mix={expert: 1, random: 1}" clients_per_round=2 "hidden_sizes=32,32" batch_size=64)

die() { echo "$me: $*" >&2; exit 1; }
cannot_run() { echo "$me: skipped: $*" >&2; exit 77; }
say() { printf '%s [%s] %s\n' "$(date -u +%H:%M:%S)" "$me" "$*" | tee -a "$state/compose-smoke.log"; }

[[ $(id -u) -eq 0 ]] || cannot_run "a private dockerd needs root (this is uid $(id -u))"
[[ -x $python ]] || die "$python does not exist: run 'make .venv/.installed-stamp' first (or set PYTHON)"
compose_bin=$("$python" -c 'import compose, pathlib; print(pathlib.Path(compose.__file__).parent / "docker-compose")' 2>/dev/null) ||
    die "compose-go is not installed in $python (pip install compose-go==2.40.3)"
# Not .venv/bin/docker-compose: that Python wrapper of compose-go always exits 0.
[[ -x $compose_bin ]] || die "$compose_bin is not executable"

exec 9>/run/fedora-compose-smoke.lock
flock -n 9 || die "another compose-smoke holds /run/fedora-compose-smoke.lock"
mkdir -p "$state"
: >"$state/compose-smoke.log"  # this run's steps and measurements, kept after it

# --- Docker engine and debootstrap from Debian when missing ---------------------------------------
if ! command -v dockerd >/dev/null || ! command -v debootstrap >/dev/null; then
    command -v apt-get >/dev/null || cannot_run "dockerd or debootstrap is missing and there is no apt-get to install them"
    say "installing docker.io and debootstrap from Debian"
    # Debian's docker.io starts the system's dockerd unless policy-rc.d forbids it; this run uses its own.
    made_policy=0
    if [[ ! -e /usr/sbin/policy-rc.d ]]; then
        printf '#!/bin/sh\nexit 101\n' >/usr/sbin/policy-rc.d && chmod 755 /usr/sbin/policy-rc.d && made_policy=1
    fi
    installed=0
    if apt-get update -qq >"$state/apt.log" 2>&1 &&
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends docker.io debootstrap \
            >>"$state/apt.log" 2>&1; then
        installed=1
    fi
    ((made_policy == 0)) || rm -f /usr/sbin/policy-rc.d
    ((installed == 1)) || cannot_run "apt-get could not install docker.io and debootstrap: $(tail -n 1 "$state/apt.log")"
fi
command -v docker >/dev/null || die "no docker CLI on PATH after installing docker.io"

# --- everything this run starts is stopped by pid, however it ends ---------------------------------
work=""
dockerd_pid=""
engine_children=""
index_pid=""
made_bridge=0
compose_files=()

stop_pid() {  # stop_pid PID SECONDS: TERM, then KILL after SECONDS
    local pid=$1 deadline=$((SECONDS + $2))
    kill -TERM "$pid" 2>/dev/null || return 0
    while kill -0 "$pid" 2>/dev/null && ((SECONDS < deadline)); do sleep 0.5; done
    if kill -0 "$pid" 2>/dev/null; then
        echo "$me: pid $pid did not stop within $2 s: killed" >&2
        kill -KILL "$pid" 2>/dev/null || true
    fi
}

cleanup() {
    local status=$?
    set +e
    trap - EXIT
    if [[ -n $dockerd_pid && ${#compose_files[@]} -gt 0 ]]; then
        if ((status != 0)); then
            echo "$me: failed; the last lines of each service:" >&2
            "$compose_bin" "${compose_files[@]}" logs --no-color --tail 30 >&2 2>&1
        fi
        "$compose_bin" "${compose_files[@]}" down -v --remove-orphans --timeout 10 >/dev/null 2>&1
    fi
    if [[ -n $dockerd_pid ]]; then
        # Only this private engine's containers and networks: none may outlive the run (a network's
        # bridge interface would stay on the host).
        docker ps -aq | xargs -r docker rm -f >/dev/null 2>&1
        docker network prune -f >/dev/null 2>&1
        docker image prune -f >/dev/null 2>&1  # images replaced by this build: the kept data root stays bounded
        stop_pid "$dockerd_pid" "$ENGINE_STOP_S"
        for pid in $engine_children; do stop_pid "$pid" 10; done  # its containerd, if it outlived it
    fi
    [[ -z $index_pid ]] || stop_pid "$index_pid" 10
    ((made_bridge == 0)) || ip link delete "$bridge" 2>/dev/null
    [[ -z $work ]] || rm -rf "$work"
    exit "$status"
}
trap cleanup EXIT
trap 'exit 143' TERM  # a stopped run still cleans up
trap 'exit 130' INT

# --- the private engine ---------------------------------------------------------------------------
if [[ -f $run_root/dockerd.pid ]] && kill -0 "$(cat "$run_root/dockerd.pid")" 2>/dev/null; then
    die "a dockerd (pid $(cat "$run_root/dockerd.pid")) already runs on $run_root: not started by this run, left alone"
fi
# A $bridge still here is an earlier run's (this dockerd is not running): it is reused and removed.
if ! ip link show "$bridge" >/dev/null 2>&1; then
    if ip -4 route show | grep -q "^${bridge_cidr%.*}\."; then
        die "${bridge_cidr%.*}.0/24 is already routed on this machine; the private bridge needs it"
    fi
    ip link add name "$bridge" type bridge || cannot_run "cannot create a bridge interface ($bridge)"
    ip addr add "$bridge_cidr" dev "$bridge"
    ip link set "$bridge" up
fi
made_bridge=1
mkdir -p "$run_root"
say "starting a private dockerd (data root $state/engine)"
# No iptables rules, NAT or ip_forward: containers reach only each other and this host's bridge
# address (the wheelhouse), and the host's firewall and forwarding stay as they are.
setsid dockerd --data-root "$state/engine" --exec-root "$run_root/exec" --pidfile "$run_root/dockerd.pid" \
    -H "$DOCKER_HOST" --bridge "$bridge" --iptables=false --ip-forward=false --ip-masq=false \
    --default-address-pool "base=$address_pool,size=24" --storage-driver overlay2 \
    >"$run_root/dockerd.log" 2>&1 </dev/null &
dockerd_pid=$!
deadline=$((SECONDS + ENGINE_READY_S))
until docker version >/dev/null 2>&1; do
    if ! kill -0 "$dockerd_pid" 2>/dev/null; then
        reason=$(grep -E 'level=(error|fatal)|failed to start' "$run_root/dockerd.log" | tail -n 1)
        dockerd_pid=""
        cannot_run "dockerd exited at start: ${reason:-$(tail -n 1 "$run_root/dockerd.log")}"
    fi
    ((SECONDS < deadline)) || die "dockerd did not answer on $DOCKER_HOST within ${ENGINE_READY_S} s ($run_root/dockerd.log)"
    sleep 0.5
done
engine_children=$(ps -o pid= --ppid "$dockerd_pid" | tr -s ' \n' ' ')
say "dockerd $(docker version --format '{{.Server.Version}}') ready (pid $dockerd_pid, storage $(docker info --format '{{.Driver}}'))"

env_value() {  # env_value NAME: its value in docker/.env
    local value
    value=$(sed -n "s/^$1=//p" docker/.env)
    [[ -n $value ]] || die "docker/.env does not set $1"
    printf '%s\n' "$value"
}
python_image=$(env_value PYTHON_IMAGE)
torch_version=$(env_value TORCH_VERSION)
image="$(env_value FEDORA_IMAGE):$(env_value FEDORA_TAG)"

# --- the base image -------------------------------------------------------------------------------
python_minor=$(sed -n 's/^python:\([0-9]*\.[0-9]*\).*/\1/p' <<<"$python_image")
case $python_minor in
    3.11) release=bookworm ;;
    3.13) release=trixie ;;
    *) die "PYTHON_IMAGE '$python_image' in docker/.env: no Debian release with Python '$python_minor' to build a local base from" ;;
esac
local_base=fedora-local/python:$python_minor-$release
if docker image inspect "$python_image" >/dev/null 2>&1; then
    base=$python_image
elif docker image inspect "$local_base" >/dev/null 2>&1; then
    base=$local_base
elif timeout 60 docker pull --quiet "$python_image" >/dev/null 2>&1; then
    base=$python_image
else
    say "$python_image cannot be pulled: building $local_base with debootstrap ($release)"
    rootfs=$state/base-rootfs
    rm -rf "$rootfs"
    debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates "$release" "$rootfs" \
        http://deb.debian.org/debian >"$state/debootstrap.log" 2>&1 || die "debootstrap failed ($state/debootstrap.log)"
    # Like python:*-slim: a `python` with pip and venv first on PATH (Debian's own python3 refuses pip).
    chroot "$rootfs" /usr/bin/python3 -m venv /opt/python
    rm -rf "$rootfs"/var/lib/apt/lists/* "$rootfs"/var/cache/apt/* "$rootfs"/usr/share/doc "$rootfs"/usr/share/man
    tar -C "$rootfs" -c . | docker import \
        --change 'ENV PATH=/opt/python/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
        --change 'ENV LANG=C.UTF-8' --change 'CMD ["python"]' - "$local_base" >/dev/null
    rm -rf "$rootfs"
    base=$local_base
fi
say "base image $base ($(docker run --rm --entrypoint python "$base" --version 2>/dev/null))"

# --- the wheelhouse, served on the private bridge -------------------------------------------------
lock_sum=$(cat docker/requirements.lock <(echo "torch==$torch_version") | sha256sum | cut -d' ' -f1)
if [[ $(cat "$wheelhouse/.lock-sha256" 2>/dev/null) != "$lock_sum" ]]; then
    say "downloading the wheelhouse ($wheelhouse)"
    mkdir -p "$wheelhouse"
    # pip wheel, not pip download --only-binary: a package published only as an sdist (rliable 1.2.0) is
    # built into a wheel here, the rest are downloaded as they are.
    "$python" -m pip wheel --quiet --no-deps -w "$wheelhouse" \
        -r docker/requirements.lock "torch==$torch_version" >"$state/pip-download.log" 2>&1 ||
        { tail -n 5 "$state/pip-download.log" >&2; die "pip download into $wheelhouse failed ($state/pip-download.log)"; }
    # A PEP 503 index of symlinks: /simple/<name>/<wheel>, so pip can use it as --index-url.
    "$python" - "$wheelhouse" <<'PYTHON'
import os, re, shutil, sys
root = sys.argv[1]
shutil.rmtree(f"{root}/simple", ignore_errors=True)
for wheel in sorted(os.listdir(root)):
    if wheel.endswith(".whl"):
        name = re.sub(r"[-_.]+", "-", wheel.split("-")[0]).lower()
        os.makedirs(f"{root}/simple/{name}", exist_ok=True)
        os.symlink(f"../../{wheel}", f"{root}/simple/{name}/{wheel}")
PYTHON
    echo "$lock_sum" >"$wheelhouse/.lock-sha256"
fi
"$python" -m http.server --bind "$gateway" --directory "$wheelhouse" "$index_port" >/dev/null 2>&1 &
index_pid=$!
deadline=$((SECONDS + 30))
until timeout 2 bash -c "exec 3<>/dev/tcp/$gateway/$index_port" 2>/dev/null; do
    kill -0 "$index_pid" 2>/dev/null || { index_pid=""; die "the wheelhouse server on $gateway:$index_port exited"; }
    ((SECONDS < deadline)) || die "the wheelhouse server on $gateway:$index_port did not start within 30 s"
    sleep 0.5
done

# --- a copy of this checkout with real keys, certificates and volumes in it -----------------------
work=$(mktemp -d /tmp/fedora-compose-smoke.XXXXXX)
context=$work/context
mkdir "$context"
# The checkout as git sees it (.git, tracked and not-ignored files), not the caches and run directories
# beside it, which a job may be writing while this copies.
(cd "$repo" && { printf '.git\0'; git ls-files -z --cached --others --exclude-standard; }) |
    tar -C "$repo" --null --verbatim-files-from -T - -c | tar -C "$context" -x
cd "$context/docker"
bash ../deploy/make-certs.sh --out certs --sans "DNS:superlink" --clients 2 >/dev/null
mkdir -p volumes/superlink-state volumes/runs volumes/client-000/data volumes/client-000/state \
    volumes/client-001/data volumes/client-001/state
echo "must not reach the image" >volumes/runs/canary.txt
export FEDORA_UID=0 FEDORA_GID=0  # as docs/deployment.md says: the owner of certs/ and volumes/ (root here)
export PYTHON_IMAGE=$base TORCH_INDEX_URL=http://$gateway:$index_port/simple \
    PIP_INDEX_URL=http://$gateway:$index_port/simple PIP_TRUSTED_HOST=$gateway
for secret in ../.git .env certs/ca.key certs/superlink.key certs/supernodes/client-000.key \
    certs/superexec/client-000.secret volumes/runs/canary.txt; do
    [[ -e $secret ]] || die "the build context lacks $secret, so the image check below would prove nothing"
done

# --- the image, with the classic builder ----------------------------------------------------------
say "building $image with the classic builder"
started=$SECONDS
DOCKER_BUILDKIT=0 timeout "$BUILD_S" "$compose_bin" build >"$work/build.log" 2>&1 ||
    { tail -n 30 "$work/build.log" >&2; die "the image build failed"; }
build_s=$((SECONDS - started))
grep -q "Sending build context to Docker daemon" "$work/build.log" || die "the build did not use the classic builder"
size_mb=$(( $(docker image inspect --format '{{.Size}}' "$image") / 1000000 ))
say "built $image: ${size_mb} MB in ${build_s} s"
# /app/certs is the image's own (empty) mount point; the copied checkout is /app/src.
leaked=$(docker run --rm --entrypoint bash "$image" -c "find /app/src \( -name .git -o -name .env -o -name certs \
    -o -name volumes \) -print; find /app -type f \( -name '*.key' -o -name '*.secret' -o -name '*.crt' \
    -o -name '*.pub' -o -name canary.txt \) -print" 2>/dev/null)
[[ -z $leaked ]] || die "the image holds what .dockerignore must keep out: ${leaked//$'\n'/ }"
say "image check: no .git, .env, key, certificate, secret or volume under /app"

# --- insecure federation: compose.yml --------------------------------------------------------------
check_run() {  # check_run RUN_DIR ROUNDS: summary.json and one metrics.csv row per round; prints the rows' facts
    "$python" - "$1" "$2" <<'PYTHON'
import csv, json, sys
from pathlib import Path
run_dir, rounds = Path(sys.argv[1]), int(sys.argv[2])
summary = json.loads((run_dir / "summary.json").read_text())
rows = list(csv.DictReader((run_dir / "metrics.csv").open()))
assert [int(r["round"]) for r in rows] == list(range(1, rounds + 1)), f"rounds in metrics.csv: {[r['round'] for r in rows]}"
for row in rows:
    print(f"round {row['round']}: clients_used={row['clients_used']} dropped='{row['dropped_clients']}' "
          f"round_wall_s={row['round_wall_s']}")
print("summary:", ", ".join(f"{k}={v}" for k, v in summary.items() if not isinstance(v, (dict, list)))[:400])
PYTHON
}
checked() {  # checked RUN_DIR ROUNDS: check_run, its lines logged
    check_run "$@" | tee -a "$state/compose-smoke.log"
}
rows_field() {  # rows_field RUN_DIR ROUND FIELD
    "$python" -c 'import csv, sys; print([r for r in csv.DictReader(open(sys.argv[1])) if r["round"] == sys.argv[2]][0][sys.argv[3]])' \
        "$1/metrics.csv" "$2" "$3"
}

compose_files=(-f compose.yml)
say "preparing a 2-client pendulum experiment in the serverapp container"
"$compose_bin" "${compose_files[@]}" run --rm --no-deps --entrypoint python serverapp \
    /app/src/deploy/prepare-experiment.py --out /app/runs /app/src/common/runs/configs/pendulum.yaml \
    "${TINY_RUN[@]/#/--set=}" >"$work/prepare.log" 2>&1 || { cat "$work/prepare.log" >&2; die "prepare-experiment.py failed"; }
cp volumes/runs/data/pendulum/*/client_000.npz volumes/client-000/data/
cp volumes/runs/data/pendulum/*/client_001.npz volumes/client-001/data/

submit() {  # submit RUN_NAME [submit-run.sh options]: in a serverapp container, as docs/deployment.md does
    local name=$1
    shift
    timeout "$RUN_S" "$compose_bin" "${compose_files[@]}" run --rm --no-deps --entrypoint bash serverapp \
        /app/src/deploy/submit-run.sh --superlink superlink:9091 --flwr-home /tmp/flwr-submit --wait 90 \
        --config /app/runs/config.yaml --run-dir "/app/runs/$name" "$@" >"$work/$name.log" 2>&1
}

say "compose.yml: up, and a 2-round run submitted at once (submit-run.sh --wait)"
started=$SECONDS
"$compose_bin" "${compose_files[@]}" up -d >/dev/null 2>&1 || die "docker compose up failed"
submit insecure --insecure ||
    { tail -n 30 "$work/insecure.log" >&2; die "the insecure run failed (submit-run.sh's exit status)"; }
say "insecure run finished in $((SECONDS - started)) s from 'up'"
checked volumes/runs/insecure 2
for round in 1 2; do
    [[ $(rows_field volumes/runs/insecure "$round" clients_used) == 2 ]] || die "insecure round $round did not use both clients"
done
"$compose_bin" "${compose_files[@]}" down -v >/dev/null 2>&1

# --- TLS with SuperNode authentication: a SuperNode crashes after round 1 --------------------------
compose_files=(-f compose.yml -f compose-tls.yml)
say "compose.yml + compose-tls.yml: up (keys registered by register-supernodes), a 3-round run"
"$compose_bin" "${compose_files[@]}" up -d >/dev/null 2>&1 || die "docker compose up (TLS) failed"
# A round includes each SuperNode's `flwr-clientapp` start (torch's import): over 30 s for a healthy client on
# a loaded CI machine, where a 30 s timeout once dropped client-000. With 90 s, the killed SuperNode may come
# back within round 2: Docker restarts it, and once its old heartbeat has expired (about 60 s) the SuperLink
# activates it under the same node ID (its key's), and it answers round 2's message. Both outcomes are right.
submit tls --ca-cert /app/certs/ca.crt --overrides 'rounds=3;round_timeout_s=90' &
submit_pid=$!
deadline=$((SECONDS + RUN_S))
until [[ -s volumes/runs/tls/metrics.csv ]] && grep -q '^1,' volumes/runs/tls/metrics.csv; do
    kill -0 "$submit_pid" 2>/dev/null || { tail -n 30 "$work/tls.log" >&2; die "the TLS run ended before round 1 was recorded"; }
    ((SECONDS < deadline)) || die "no round 1 in the TLS run within ${RUN_S} s"
    sleep 0.5
done
victim=$("$compose_bin" "${compose_files[@]}" ps -q supernode-2)
restarts_before=$(docker inspect --format '{{.RestartCount}}' "$victim")
# SIGKILL to the SuperNode's process from the host, as a crash or the OOM killer would: `docker kill`
# counts as a manual stop, after which Docker restarts no container whatever its restart policy.
kill -KILL "$(docker inspect --format '{{.State.Pid}}' "$victim")"
killed_at=$SECONDS
say "round 1 recorded: supernode-2 (client-001) killed"
wait "$submit_pid" || { tail -n 30 "$work/tls.log" >&2; die "the TLS run failed after the SuperNode was killed"; }
checked volumes/runs/tls 3
[[ $(rows_field volumes/runs/tls 1 clients_used) == 2 ]] || die "TLS round 1 did not use both clients"
if [[ $(rows_field volumes/runs/tls 2 clients_used) == 2 ]]; then
    say "the TLS run finished; supernode-2 was back within round 2's timeout and client-001 took part in it"
else
    [[ $(rows_field volumes/runs/tls 2 dropped_clients) == *client-001* ]] || die "TLS round 2 does not name client-001 as dropped"
    say "the TLS run finished with client-001 named as dropped in round 2"
fi

# Docker's restart policy brings it back; the SuperLink accepts it once the old node's heartbeat expired.
deadline=$((SECONDS + REACTIVATE_S))
until (($(docker inspect --format '{{.RestartCount}}' "$victim") > restarts_before)) &&
    [[ $(docker inspect --format '{{.State.Running}}' "$victim") == true ]] &&
    (($("$compose_bin" "${compose_files[@]}" logs --no-color superlink 2>&1 | grep -c 'Activated node_id') >= 3)); do
    ((SECONDS < deadline)) || die "supernode-2 was not restarted and re-activated within ${REACTIVATE_S} s of the kill"
    sleep 1
done
say "supernode-2 restarted by Docker ($(docker inspect --format '{{.RestartCount}}' "$victim") restarts) and re-activated $((SECONDS - killed_at)) s after the kill"
submit tls-after --ca-cert /app/certs/ca.crt --overrides 'rounds=1' ||
    { tail -n 30 "$work/tls-after.log" >&2; die "the run after the restart failed"; }
checked volumes/runs/tls-after 1
[[ $(rows_field volumes/runs/tls-after 1 clients_used) == 2 ]] || die "client-001 did not take part again after its restart"
say "client-001 took part again"
"$compose_bin" "${compose_files[@]}" down -v >/dev/null 2>&1
compose_files=()
say "passed"
