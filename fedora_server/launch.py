"""Start a real Flower federation on this machine and stop everything it started.

Simulation: a ``flower-superlink --simulation`` plus ``flwr run``.
Processes: a ``flower-superlink``, one ``flower-supernode`` per client (each with
its own dataset through ``--node-config``) plus ``flwr run``; every process
talks over loopback.

Both keep Flower's state in a private ``FLWR_HOME`` inside the run directory and
pass ``--disable-runtime-dependency-installation``, so nothing is downloaded: the
apps run in this Python environment.
"""

from __future__ import annotations

import datetime
import ipaddress
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import NameOID

from common.data.partitions import client_dataset_path, client_name
from common.files import write_json
from common.runs.config import ExperimentConfig, run_config_defaults
from common.runs.offline import client_files

APP_NAME = "fedora-app"  # the Flower App `flwr run` submits; its components come from this installed package
# The app's run-config keys and defaults, as pyproject's [tool.flwr.app.config] declares them.
RUN_CONFIG_DEFAULTS = {"config-file": "", "overrides": "", "run-dir": "", **run_config_defaults()}
BIN = Path(sys.executable).parent
STOP_GRACE_S = 10.0


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


# A SuperLink that has not exited is still starting: on a host busy with other work its imports alone took
# over 60 s here. A dead one fails at once (below), so the long bound only ever waits on a live process.
SUPERLINK_START_S = 300.0


def wait_for_port(port: int, process: subprocess.Popen, timeout_s: float = SUPERLINK_START_S) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"{process.args[0]} exited with code {process.returncode} before listening on {port}")
        with socket.socket() as probe:
            if probe.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    raise TimeoutError(f"nothing listened on 127.0.0.1:{port} within {timeout_s:.0f} s")


def descendants(pid: int) -> list[int]:
    """All live descendants of ``pid`` (from /proc), children first."""
    parents: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                parent = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            parents.setdefault(parent, []).append(int(entry.name))
    found, frontier = [], [pid]
    while frontier:
        children = parents.get(frontier.pop(), [])
        found += children
        frontier += children
    return found


@dataclass
class ProcessGroup:
    """The processes one launch started; :meth:`stop_all` ends them (and their children) by pid."""

    log_dir: Path
    processes: list[subprocess.Popen] = field(default_factory=list)
    # Set in the environment of everything this launch starts; finds processes that left the tree
    # (Ray daemonises some of its own) so they are stopped too.
    env_marker: str | None = None
    reaper: subprocess.Popen | None = None

    def start(
        self, name: str, command: list[str], env: dict[str, str], stream_output: bool = False
    ) -> subprocess.Popen:
        log_file = None if stream_output else open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 (closed once Popen holds it)
        process = subprocess.Popen(
            command,
            env=env,
            cwd=self.log_dir,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if stream_output else log_file,
            stderr=subprocess.STDOUT,
        )
        if log_file is not None:
            log_file.close()
        self.processes.append(process)
        return process

    def stop(self, process: subprocess.Popen, sig: int = signal.SIGTERM) -> None:
        """End ``process`` and everything it spawned, waiting up to STOP_GRACE_S before SIGKILL."""
        family = [process.pid, *descendants(process.pid)]
        for pid in family:
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + STOP_GRACE_S
        while time.monotonic() < deadline and any(is_alive(pid) for pid in family):
            process.poll()
            time.sleep(0.1)
        for pid in family:
            if is_alive(pid):
                try:
                    os.kill(pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
        process.wait()

    def stop_all(self) -> None:
        self.record_peak_memory()
        for process in reversed(self.processes):
            self.stop(process)
        self.stop_marked()
        if self.reaper is not None:
            self.reaper.kill()
            self.reaper.wait()

    def stop_marked(self) -> None:
        """SIGTERM, then SIGKILL, every process still carrying this launch's environment marker."""
        if self.env_marker is not None:
            stop_marked(self.env_marker.encode() + b"\0")

    def start_reaper(self) -> subprocess.Popen:
        """The watchdog that stops this launch's processes should this process die without cleaning up."""
        assert self.env_marker is not None
        reaper = subprocess.Popen(
            [sys.executable, "-m", "fedora_server.reaper", str(os.getpid()), self.env_marker],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            start_new_session=True,
        )
        self.reaper = reaper
        return reaper

    def record_peak_memory(self) -> None:
        """Peak resident memory (VmHWM) of every live process of this launch, to ``memory.json``."""
        peaks = []
        for process in self.processes:
            for pid in [process.pid, *descendants(process.pid)]:
                try:
                    status = Path(f"/proc/{pid}/status").read_text()
                    command = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
                except OSError:
                    continue
                fields = dict(line.split(":", 1) for line in status.splitlines() if ":" in line)
                if "VmHWM" in fields:
                    program = " ".join(part.decode(errors="replace") for part in command[:3] if part)
                    peaks.append(
                        {"pid": pid, "program": program, "peak_rss_mb": int(fields["VmHWM"].split()[0]) / 1024}
                    )
        write_json(self.log_dir / "memory.json", peaks)


def stop_marked(marker: bytes) -> None:
    """SIGTERM, then SIGKILL, every live process (other than this one) whose environment holds ``marker``."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        deadline = time.monotonic() + STOP_GRACE_S
        while time.monotonic() < deadline:
            left = marked_processes(marker)
            if not left:
                return
            for pid in left:
                try:
                    os.kill(pid, sig)
                except ProcessLookupError:
                    pass
            time.sleep(0.2)


def marked_processes(marker: bytes) -> list[int]:
    """Live processes (other than this one) whose environment contains ``marker``."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and int(entry.name) != os.getpid():
            try:
                if marker in (entry / "environ").read_bytes() and is_alive(int(entry.name)):
                    found.append(int(entry.name))
            except OSError:
                continue
    return found


def is_alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def flower_env(flwr_home: Path, host: dict[str, str] | None = None) -> dict[str, str]:
    """The environment of a launch's processes; ``host`` adds the clients' host settings (FEDORA_*)."""
    # RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO=0: the behaviour Ray's FutureWarning announces, so it does not warn
    env = dict(
        os.environ,
        FLWR_HOME=str(flwr_home),
        PYTHONUNBUFFERED="1",
        RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO="0",
        **(host or {}),
    )
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    return env


def host_settings(config: ExperimentConfig, partition: Path) -> dict[str, str]:
    """What this host tells the ClientApps it runs: the device, threads and data the launcher's config names
    (a ClientApp takes them from its node config or environment, never from the server's config)."""
    settings = {
        "FEDORA_DEVICE": config.device,
        "FEDORA_TORCH_THREADS": str(config.torch_threads),
        "FEDORA_PARTITION_DIR": str(partition),
    }
    if config.client_datasets:  # task offline: simulated client k reads the k-th file, under its own name
        settings["FEDORA_CLIENT_DATASETS"] = json.dumps(
            [[name, str(path.resolve())] for name, path in client_files(config).items()]
        )
    return settings


def make_loopback_certificates(directory: Path) -> Path:
    """A CA and a 127.0.0.1 server certificate for one launch's SuperLink, readable by this user only; returns
    the directory (ca.crt, superlink.crt, superlink.key). Flower's open-source SuperLink authenticates no
    Control API user, so TLS is what keeps other local users from talking to it without the CA."""
    directory.mkdir(parents=True, exist_ok=True, mode=0o700)
    now = datetime.datetime.now(datetime.UTC)
    ca_key, server_key = ec.generate_private_key(ec.SECP256R1()), ec.generate_private_key(ec.SECP256R1())
    ca_name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "fedora run CA")])
    ca = (
        x509.CertificateBuilder()
        .subject_name(ca_name)
        .issuer_name(ca_name)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(now + datetime.timedelta(days=7))
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .sign(ca_key, hashes.SHA256())
    )
    server = (
        x509.CertificateBuilder()
        .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")]))
        .issuer_name(ca_name)
        .public_key(server_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(now + datetime.timedelta(days=7))
        .add_extension(
            x509.SubjectAlternativeName([x509.DNSName("localhost"), x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    key_bytes = server_key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    for name, payload in (
        ("ca.crt", ca.public_bytes(serialization.Encoding.PEM)),
        ("superlink.crt", server.public_bytes(serialization.Encoding.PEM)),
        ("superlink.key", key_bytes),
    ):
        path = directory / name
        path.touch(mode=0o600)
        path.write_bytes(payload)
    return directory


def write_connection(federation: Federation) -> None:
    """The SuperLink connection `flwr run` uses (Flower keeps connections in $FLWR_HOME/config.toml)."""
    lines = [
        "[superlink]",
        'default = "fedora"',
        "",
        "[superlink.fedora]",
        f'address = "127.0.0.1:{federation.port}"',
        f'root-certificates = "{federation.tls / "ca.crt"}"',
    ]
    federation.flwr_home.mkdir(parents=True, exist_ok=True)
    (federation.flwr_home / "config.toml").write_text("\n".join(lines) + "\n")


@dataclass(frozen=True)
class Federation:
    """A running SuperLink: Flower 1.42 serves its Fleet, Control and Runtime APIs on one HTTP port."""

    port: int
    flwr_home: Path
    tls: Path  # this launch's CA and SuperLink certificate (make_loopback_certificates)
    env: dict[str, str]  # the environment its processes run with


@contextmanager
def superlink(
    group: ProcessGroup,
    flwr_home: Path,
    simulation: bool,
    extra_args: list[str] | None = None,
    host: dict[str, str] | None = None,
) -> Iterator[tuple[Federation, subprocess.Popen]]:
    port = free_port()
    tls = make_loopback_certificates(flwr_home / "tls")
    command = [
        str(BIN / "flower-superlink"),
        "--ssl-ca-certfile",
        str(tls / "ca.crt"),
        "--ssl-certfile",
        str(tls / "superlink.crt"),
        "--ssl-keyfile",
        str(tls / "superlink.key"),
        "--disable-runtime-dependency-installation",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        *(extra_args or []),
    ]
    if simulation:
        command.append("--simulation")
    env = flower_env(flwr_home, host)
    process = group.start("superlink", command, env)
    wait_for_port(port, process)
    yield Federation(port, flwr_home, tls, env), process


def start_supernode(group: ProcessGroup, federation: Federation, index: int, node_config: str) -> subprocess.Popen:
    command = [
        str(BIN / "flower-supernode"),
        "--root-certificates",
        str(federation.tls / "ca.crt"),
        "--superlink",
        f"127.0.0.1:{federation.port}",
        "--host",
        "127.0.0.1",
        "--port",
        str(free_port()),
        "--node-config",
        node_config,
    ]
    return group.start(f"supernode-{index:03d}", command, federation.env)


def node_config_for(config: ExperimentConfig, partition: Path, index: int, state_dir: Path) -> str:
    """What a SuperNode tells its ClientApp: where its private data is, its name, where to keep its state."""
    if config.client_datasets:  # task offline: the client's own file, in its own format
        name, path = list(client_files(config).items())[index]
        return f"dataset-path='{path.resolve()}' client-name='{name}' state-dir='{state_dir}'"
    dataset = client_dataset_path(partition, index)
    return f"dataset-path='{dataset}' client-name='{client_name(index)}' state-dir='{state_dir}'"


def write_flower_app(directory: Path) -> Path:
    """A Flower App directory holding only a pyproject.toml that names this package's ServerApp and ClientApp.

    Its FAB carries no code: with runtime dependency installation disabled, the apps import
    ``fedora_server`` and ``fedora_client`` from this Python environment, so an installed copy works
    from any directory, and a checkout runs its own code.
    """
    try:
        package_version = version("fedora-flower")
    except PackageNotFoundError:  # run from a source tree that was never installed
        package_version = "0.0.0"
    run_config = "\n".join(f"{key} = {toml_value(value)}" for key, value in RUN_CONFIG_DEFAULTS.items())
    app = directory / APP_NAME
    app.mkdir(parents=True, exist_ok=True)
    (app / "pyproject.toml").write_text(f"""[build-system]
requires = ["setuptools>=68"]
build-backend = "setuptools.build_meta"

[project]
name = "{APP_NAME}"
version = "{package_version}"
description = "FEDORA's ServerApp and ClientApp, from the installed fedora-flower package"
license = "Apache-2.0"
dependencies = []

[tool.flwr.app]
publisher = "fedora"

[tool.flwr.app.components]
serverapp = "fedora_server.app:app"
clientapp = "fedora_client.app:app"

[tool.flwr.app.config]
{run_config}
""")
    return app


def toml_value(value: bool | int | float | str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    return json.dumps(value)  # a TOML basic string is a JSON string


def simulation_config(num_supernodes: int, cpus_per_client: int) -> list[str]:
    """`flwr run --federation-config` of a simulation: its SuperNodes and each ClientApp's resources."""
    return [
        f"num-supernodes={num_supernodes}",
        f"client-resources-num-cpus={cpus_per_client}",
        "client-resources-num-gpus=0.0",
    ]


def flwr_run_command(app: Path, run_config: dict[str, str], federation_config: list[str] | None = None) -> list[str]:
    overrides = " ".join(f"{key}='{value}'" for key, value in run_config.items())
    command = [str(BIN / "flwr"), "run", str(app), "fedora", "--stream", "--run-config", overrides]
    return command + (["--federation-config", " ".join(federation_config)] if federation_config else [])


def stream_until_done(
    process: subprocess.Popen, run_dir: Path, timeout_s: float, console: Callable[[str], None] = print
) -> int:
    """Hand each line of Flower's streamed logs to ``console``; return when the run's summary exists or
    ``flwr run`` exits."""
    assert process.stdout is not None
    os.set_blocking(process.stdout.fileno(), False)
    deadline = time.monotonic() + timeout_s
    buffer = b""
    while time.monotonic() < deadline:
        chunk = process.stdout.read() or b""
        buffer += chunk
        *lines, buffer = buffer.split(b"\n")
        for line in lines:
            console(line.decode(errors="replace"))
        if process.poll() is not None:
            return process.returncode
        if (run_dir / "summary.json").is_file():
            time.sleep(1.0)  # let the last log lines arrive
            for line in (buffer + (process.stdout.read() or b"")).decode(errors="replace").splitlines():
                console(line)
            return 0
        if not chunk:
            time.sleep(0.2)
    raise TimeoutError(f"the federation did not finish within {timeout_s:.0f} s")


def run_federation(
    config: ExperimentConfig,
    run_dir: Path,
    config_file: Path,
    partition: Path,
    processes: bool,
    timeout_s: float,
    console: Callable[[str], None] = print,
) -> int:
    """Run ``config`` as a Flower federation; returns flwr run's exit status. Always stops what it started."""
    flwr_home = run_dir / ".flwr"
    log_dir = run_dir / "logs"
    log_dir.mkdir(parents=True, exist_ok=True)
    group = ProcessGroup(log_dir, env_marker=f"FLWR_HOME={flwr_home}")
    group.start_reaper()
    try:
        with superlink(group, flwr_home, simulation=not processes, host=host_settings(config, partition)) as (
            federation,
            _,
        ):
            if processes:
                write_connection(federation)
                federation_config = None
                for index in range(config.num_clients):
                    start_supernode(
                        group, federation, index, node_config_for(config, partition, index, run_dir / "client-state")
                    )
            else:
                write_connection(federation)
                federation_config = simulation_config(
                    config.num_clients, max(1, (os.cpu_count() or 1) // config.parallel_clients)
                )
            app = write_flower_app(flwr_home)
            runner = group.start(
                "flwr-run",
                flwr_run_command(app, {"config-file": str(config_file), "run-dir": str(run_dir)}, federation_config),
                federation.env,
                stream_output=True,
            )
            return stream_until_done(runner, run_dir, timeout_s, console)
    finally:
        group.stop_all()
