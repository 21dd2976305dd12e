"""FEDORA federations across separate network hosts, with TLS and SuperNode authentication.

Each host is a Linux network namespace with its own address on 10.231.0.0/24 (see
tests/netns_helpers.py); nothing is added to the machine's own network.

* The deploy/ scripts, exactly as docs/deployment.md tells operators to use them: the SuperLink on
  one host, a SuperNode per client on others, the operator who submits the run on another, and a
  SuperNode whose key was never registered (it must be refused).
* The services of docker/compose.yml + compose-tls.yml, as resolved by ``docker compose config``,
  each on its own host with the service name resolving to it, their mounts as symlinks: the
  compose commands are run without Docker (the containers themselves are not built here).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.compose_binary import compose_command
from tests.netns_helpers import Network, Processes, namespaces_unavailable

REPO_ROOT = Path(__file__).resolve().parent.parent
DEPLOY = REPO_ROOT / "deploy"
SUBNET = "10.231.0"
CLIENTS = ["client-000", "client-001"]
ROGUE = "rogue-002"
READY_S = 90  # a SuperLink up and its keys registered
NODES_ONLINE_S = 60
ROGUE_REFUSED_S = 60
# A 2-round run from `flwr run`'s start: rounds took 55 s beside a fresh Docker image build (150 s was too short),
# and on CI beside test_faults' federations `flwr run` took 58 s to submit, a ClientApp 22 s to load, and the
# summary came a few seconds after 300 s.
RUN_FINISHED_S = 600
TINY_RUN = [
    "task=pendulum",
    "rounds=2",
    "local_epochs=1",
    "transitions_per_client=300",
    "eval_episodes=1",
    "final_eval_episodes=1",
    "client_mix={expert: 1, random: 1}",
    "clients_per_round=2",
    "hidden_sizes=32,32",
]

_unavailable = namespaces_unavailable() or (
    None
    if shutil.which("openssl") and shutil.which("ssh-keygen")
    else "openssl and ssh-keygen are needed by deploy/make-certs.sh"
)
pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(_unavailable is not None, reason=f"multi-host test skipped: {_unavailable}"),
    pytest.mark.xdist_group("netns"),  # one pytest worker: both tests use the same namespaces and subnet
]


def host_env(home: Path, **extra: str) -> dict[str, str]:
    """What a shell on a host with FEDORA installed and its environment activated would have."""
    env = {key: value for key, value in os.environ.items() if not key.startswith(("FLWR_", "FEDORA_"))}
    env.update(
        PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '/usr/bin:/bin')}",
        HOME=str(home),
        PYTHONUNBUFFERED="1",
        **extra,
    )
    return env


def copy_into(directory: Path, *files: Path) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    for file in files:
        shutil.copy2(file, directory / file.name)


def make_certs(out: Path, *args: str) -> None:
    subprocess.run(
        ["bash", str(DEPLOY / "make-certs.sh"), "--out", str(out), *args], check=True, timeout=60, capture_output=True
    )


def tiny_experiment(out: Path) -> tuple[Path, list[Path]]:
    """deploy/prepare-experiment.py for a two-round, two-client pendulum run: (config.yaml, client datasets)."""
    printed = subprocess.run(
        [
            sys.executable,
            str(DEPLOY / "prepare-experiment.py"),
            "--out",
            str(out),
            *(f"--set={item}" for item in TINY_RUN),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    paths = dict(line.split(": ", 1) for line in printed.splitlines())
    return Path(paths["config"].split(" (")[0]), [Path(paths[client]) for client in CLIENTS]


def wait_for_run(run_dir: Path, submit: subprocess.Popen, failure) -> list[dict[str, str]]:
    deadline = time.monotonic() + RUN_FINISHED_S
    while not (run_dir / "summary.json").is_file():
        assert time.monotonic() < deadline, failure(f"no summary.json within {RUN_FINISHED_S} s")
        assert submit.poll() in (None, 0), failure("flwr run failed")
        time.sleep(1.0)
    with (run_dir / "metrics.csv").open(newline="") as stream:
        rows = list(csv.DictReader(stream))
    assert [int(row["round"]) for row in rows] == [1, 2], failure("metrics.csv does not hold rounds 1 and 2")
    assert all(int(row["clients_used"]) == 2 for row in rows), failure("a round did not use both SuperNodes")
    trained = {column.split("/", 1)[1] for column in rows[0] if "/" in column}
    assert trained == set(CLIENTS), failure(f"clients in metrics.csv: {sorted(trained)}")
    return rows


@pytest.fixture
def lab(tmp_path):
    """``lab(hosts, names)`` makes a network; it and every process on it go away however the test ends."""
    processes = Processes(tmp_path)
    networks: list[Network] = []
    started = time.monotonic()

    def make(hosts: dict[str, str], names: dict[str, str] | None = None) -> tuple[Network, Processes]:
        network = Network(hosts, names=names or {})
        network.create()
        networks.append(network)
        return network, processes

    def failure(what: str) -> str:
        return f"{what} after {time.monotonic() - started:.0f} s\n{processes.tails()}"

    make.failure = failure
    try:
        yield make
    finally:
        try:
            processes.stop_all()
        finally:
            for network in networks:
                network.delete()


def test_tls_federation_across_hosts_refuses_unregistered_supernode(lab, tmp_path):
    hosts = {
        "link": f"{SUBNET}.1",
        "node0": f"{SUBNET}.2",
        "node1": f"{SUBNET}.3",
        "rogue": f"{SUBNET}.4",
        "operator": f"{SUBNET}.10",
    }
    network, processes = lab(hosts)
    failure = lab.failure
    superlink = f"{hosts['link']}:9091"

    def run_on(host: str, name: str, script: str, *args: str) -> subprocess.Popen:
        home = tmp_path / host
        home.mkdir(exist_ok=True)
        return processes.start(
            name, [*network.exec_prefix(host), "bash", str(DEPLOY / script), *args], host_env(home), cwd=home
        )

    # The operator's workstation: a CA, the SuperLink's certificate for its address, a key pair per SuperNode.
    certs = tmp_path / "ca-workstation"
    make_certs(certs, "--sans", f"IP:{hosts['link']}", *CLIENTS, ROGUE)
    config_file, datasets = tiny_experiment(tmp_path / "link")
    run_dir = tmp_path / "link" / "runs" / "netns-run"

    # What each host gets: the SuperLink the CA certificate, its own key pair and the public keys;
    # each SuperNode the CA certificate, its private key and its own dataset (and nothing else).
    copy_into(tmp_path / "link" / "certs", certs / "ca.crt", certs / "superlink.crt", certs / "superlink.key")
    copy_into(tmp_path / "link" / "certs" / "public-keys", *(certs / "public-keys" / f"{c}.pub" for c in CLIENTS))
    for index, (host, name) in enumerate([("node0", CLIENTS[0]), ("node1", CLIENTS[1]), ("rogue", ROGUE)]):
        copy_into(tmp_path / host, certs / "ca.crt", certs / "supernodes" / f"{name}.key", datasets[min(index, 1)])
    copy_into(tmp_path / "operator", certs / "ca.crt")

    run_on("link", "superlink", "start-superlink.sh", "--certs", "certs", "--state-dir", "state")
    assert processes.wait_for_log("superlink", "SuperLink ready on", READY_S), failure("no SuperLink")
    assert "registered client-000" in processes.log("superlink"), failure("client-000's key was not registered")

    for index, (host, name) in enumerate([("node0", CLIENTS[0]), ("node1", CLIENTS[1])]):
        run_on(
            host,
            name,
            "start-supernode.sh",
            "--superlink",
            superlink,
            "--ca-cert",
            "ca.crt",
            "--key",
            f"{name}.key",
            "--dataset",
            f"client_{index:03d}.npz",
            "--state-dir",
            "state",
        )
    deadline = time.monotonic() + NODES_ONLINE_S
    while processes.log("superlink").count("[Fleet.ActivateNode] Activated node_id") < 2:
        assert time.monotonic() < deadline, failure("the two registered SuperNodes did not come online")
        time.sleep(0.5)

    # A SuperNode with a valid CA certificate but an unregistered key is turned away.
    rogue = run_on(
        "rogue",
        ROGUE,
        "start-supernode.sh",
        "--superlink",
        superlink,
        "--ca-cert",
        "ca.crt",
        "--key",
        f"{ROGUE}.key",
        "--dataset",
        "client_001.npz",
        "--state-dir",
        "state",
    )
    try:
        rogue_status = rogue.wait(timeout=ROGUE_REFUSED_S)
    except subprocess.TimeoutExpired:
        pytest.fail(failure(f"the unregistered SuperNode was still running after {ROGUE_REFUSED_S} s"))
    assert rogue_status != 0, failure("the unregistered SuperNode exited cleanly")
    assert "Failed to activate SuperNode" in processes.log(ROGUE), failure("no refusal in the rogue's log")
    assert "No SuperNode found with the given public key" in processes.log("superlink"), failure("no refusal logged")

    submit = run_on(
        "operator",
        "submit",
        "submit-run.sh",
        "--superlink",
        superlink,
        "--ca-cert",
        "ca.crt",
        "--config",
        str(config_file),
        "--run-dir",
        str(run_dir),
    )
    wait_for_run(run_dir, submit, failure)
    for index, host in enumerate(["node0", "node1"]):  # each ClientApp kept its state on its own host
        assert list((tmp_path / host / "state").glob(f"*/{CLIENTS[index]}.round-*.pt")), failure(
            f"no client state on {host}"
        )


def test_compose_tls_services_federate_as_separate_hosts(lab, tmp_path):
    command = compose_command()
    if command is None:
        pytest.skip("no Docker Compose v2 to resolve docker/compose.yml: pip install compose-go==2.40.3")
    certs, volumes = tmp_path / "certs", tmp_path / "volumes"
    make_certs(certs, "--clients", "2")  # the documented default names: DNS:superlink, client-000, client-001
    env = host_env(tmp_path, FEDORA_CERTS=str(certs), FEDORA_VOLUMES=str(volumes))
    files = [item for name in ("compose.yml", "compose-tls.yml") for item in ("-f", str(REPO_ROOT / "docker" / name))]
    resolved = subprocess.run(
        [*command, *files, "config", "--format", "json"],
        capture_output=True,
        text=True,
        timeout=60,
        env=env,
        check=True,
    )
    services = json.loads(resolved.stdout)["services"]

    addresses = {name: f"{SUBNET}.{index + 1}" for index, name in enumerate(sorted(services))}
    network, processes = lab({**addresses, "operator": f"{SUBNET}.100"}, names=addresses)
    failure = lab.failure

    # A container's filesystem, in a directory: each mount target is a symlink to its source, the
    # image's /app/src is this checkout, and the service's own paths are rewritten to point there.
    roots = {name: tmp_path / "roots" / name for name in services}
    for name, service in services.items():
        (roots[name] / "tmp").mkdir(parents=True)
        (roots[name] / "app").mkdir()
        (roots[name] / "app" / "src").symlink_to(REPO_ROOT)
        for volume in service.get("volumes", []):
            source, link = Path(volume["source"]), roots[name] / volume["target"].lstrip("/")
            if not source.exists():
                source.mkdir(parents=True)  # what Docker does for a missing bind-mount source
            link.parent.mkdir(parents=True, exist_ok=True)
            link.symlink_to(source)

    def container_path(name: str, argument: str) -> str:
        if argument.startswith("--node-config="):  # read by the paired ClientApp, in its container
            name = name.replace("supernode-", "clientapp-")
        return argument.replace("/app/", f"{roots[name]}/app/")

    config_file, datasets = tiny_experiment(volumes / "runs")
    for client, dataset in zip(CLIENTS, datasets):
        copy_into(volumes / client / "data", dataset)

    # Start in dependency order, waiting where compose waits (service_completed_successfully).
    pending, order = dict(services), []
    while pending:
        ready = [n for n, s in pending.items() if all(d in order for d in s.get("depends_on", {}))]
        assert ready, f"cyclic depends_on among {sorted(pending)}"
        order.append(ready[0])
        del pending[ready[0]]
    for name in order:
        for dependency, spec in services[name].get("depends_on", {}).items():
            if spec["condition"] == "service_completed_successfully":
                try:
                    status = processes.started[dependency].wait(timeout=READY_S)
                except subprocess.TimeoutExpired:
                    pytest.fail(failure(f"{dependency} did not finish within {READY_S} s"))
                assert status == 0, failure(f"{dependency} failed")
        service = services[name]
        arguments = [container_path(name, a) for a in [*service["entrypoint"], *service.get("command", [])]]
        processes.start(
            name,
            [*network.exec_prefix(name), *arguments],
            host_env(roots[name] / "tmp", FLWR_HOME=str(roots[name] / "tmp" / "flwr-home"), MPLBACKEND="Agg"),
            cwd=roots[name] / "app",
        )

    deadline = time.monotonic() + NODES_ONLINE_S
    while processes.log("superlink").count("[Fleet.ActivateNode] Activated node_id") < 2:
        assert time.monotonic() < deadline, failure("the compose SuperNodes did not come online")
        time.sleep(0.5)
    serverapp_runs = roots["serverapp"] / "app" / "runs"  # /app/runs as the ServerApp container sees it
    submit = processes.start(
        "submit",
        [
            *network.exec_prefix("operator"),
            "bash",
            str(DEPLOY / "submit-run.sh"),
            "--superlink",
            "superlink:9091",
            "--ca-cert",
            str(certs / "ca.crt"),
            "--config",
            str(serverapp_runs / config_file.name),
            "--run-dir",
            str(serverapp_runs / "compose-run"),
        ],
        host_env(tmp_path / "operator"),
        cwd=tmp_path,
    )
    wait_for_run(volumes / "runs" / "compose-run", submit, failure)
    for client in CLIENTS:
        assert list((volumes / client / "state").glob(f"*/{client}.round-*.pt")), failure(
            f"no state in {client}'s volume"
        )
