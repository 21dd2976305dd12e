"""Several "hosts" on one Linux machine: network namespaces joined by veth pairs to a bridge.

Each host is a namespace with one interface ``eth0`` and its own IPv4 address; a separate
switch namespace holds the bridge, so nothing is added to the machine's own network stack and
deleting the namespaces removes every interface again. Processes run on a host through
``ip netns exec``; :class:`Processes` stops them (and their children) by pid.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import subprocess
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

from fedora_server.launch import descendants, is_alive

IP_TIMEOUT_S = 20.0
ETC_NETNS = Path("/etc/netns")
STOP_GRACE_S = 10.0


def _ip(*args: str, namespace: str | None = None) -> subprocess.CompletedProcess:
    command = ["ip", *(["-n", namespace] if namespace else []), *args]
    return subprocess.run(command, capture_output=True, text=True, timeout=IP_TIMEOUT_S, check=False)


def _ip_ok(*args: str, namespace: str | None = None) -> None:
    result = _ip(*args, namespace=namespace)
    if result.returncode != 0:
        raise RuntimeError(
            f"`ip {' '.join(args)}`{f' in {namespace}' if namespace else ''} failed: {result.stderr.strip()}"
        )


def namespaces_unavailable() -> str | None:
    """Why network namespaces cannot be made here, or None when they can."""
    if shutil.which("ip") is None:
        return "the `ip` command (iproute2) is not installed: apt-get install iproute2"
    if os.geteuid() != 0:
        return "making network namespaces needs root (CAP_NET_ADMIN and CAP_SYS_ADMIN)"
    probe = f"fedprobe-{secrets.token_hex(4)}"
    result = _ip("netns", "add", probe)
    if result.returncode != 0:
        return f"`ip netns add` failed (no CAP_NET_ADMIN/CAP_SYS_ADMIN in this container?): {result.stderr.strip()}"
    try:
        veth = _ip("link", "add", "eth0", "type", "veth", "peer", "name", "eth1", namespace=probe)
        if veth.returncode != 0:
            return f"cannot create veth pairs: {veth.stderr.strip()}"
        bridge = _ip("link", "add", "br0", "type", "bridge", namespace=probe)
        if bridge.returncode != 0:
            return f"cannot create a bridge: {bridge.stderr.strip()}"
    finally:
        _ip("netns", "delete", probe)
    return None


@dataclass
class Network:
    """Hosts ``name -> IPv4 address`` on one /24, each in its own namespace, behind one bridge.

    With ``names``, every host resolves those names (``name -> address``) through its own
    /etc/hosts: ``ip netns exec`` mounts /etc/netns/NAMESPACE/hosts over /etc/hosts.
    """

    hosts: Mapping[str, str]
    names: Mapping[str, str] = field(default_factory=dict)
    prefix_length: int = 24
    tag: str = field(default_factory=lambda: f"fed{os.getpid() % 100000}{secrets.token_hex(2)}")
    made: list[str] = field(default_factory=list)

    def namespace(self, host: str) -> str:
        return f"{self.tag}-{host}"

    @property
    def switch(self) -> str:
        return f"{self.tag}-switch"

    def create(self) -> None:
        """Make the switch and every host; on failure, whatever was made is deleted again."""
        try:
            self._add_namespace(self.switch)
            _ip_ok("link", "add", "br0", "type", "bridge", namespace=self.switch)
            _ip_ok("link", "set", "br0", "up", namespace=self.switch)
            for index, (host, address) in enumerate(self.hosts.items()):
                namespace = self.namespace(host)
                self._add_namespace(namespace)
                port = f"port{index}"  # the switch's end of this host's cable
                _ip_ok(
                    "link",
                    "add",
                    "eth0",
                    "netns",
                    namespace,
                    "type",
                    "veth",
                    "peer",
                    "name",
                    port,
                    namespace=self.switch,
                )
                _ip_ok("link", "set", port, "master", "br0", "up", namespace=self.switch)
                _ip_ok("addr", "add", f"{address}/{self.prefix_length}", "dev", "eth0", namespace=namespace)
                _ip_ok("link", "set", "eth0", "up", namespace=namespace)
                _ip_ok("link", "set", "lo", "up", namespace=namespace)
                if self.names:
                    etc = ETC_NETNS / namespace
                    etc.mkdir(parents=True, exist_ok=True)
                    (etc / "hosts").write_text(
                        "127.0.0.1 localhost\n" + "".join(f"{address} {name}\n" for name, address in self.names.items())
                    )
        except BaseException:
            self.delete()
            raise

    def _add_namespace(self, name: str) -> None:
        _ip_ok("netns", "add", name)
        self.made.append(name)

    def exec_prefix(self, host: str) -> list[str]:
        return ["ip", "netns", "exec", self.namespace(host)]

    def kill_host(self, host: str) -> None:
        """SIGKILL every process on ``host``: the machine dying, as the other hosts see it."""
        for pid in _namespace_pids(self.namespace(host)):
            _signal(pid, signal.SIGKILL)

    def delete(self) -> None:
        """Delete every namespace this network made (their veth pairs go with them)."""
        for name in reversed(self.made):
            for pid in _namespace_pids(name):  # only processes inside our own, uniquely named namespaces
                _signal(pid, signal.SIGKILL)
            _ip("netns", "delete", name)
            shutil.rmtree(ETC_NETNS / name, ignore_errors=True)
        self.made.clear()


def _namespace_pids(namespace: str) -> list[int]:
    result = _ip("netns", "pids", namespace)
    return [int(pid) for pid in result.stdout.split()] if result.returncode == 0 else []


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


@dataclass
class Processes:
    """Processes started for a test, each logging to ``log_dir/NAME.log``; :meth:`stop_all` ends them by pid."""

    log_dir: Path
    started: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, name: str, command: list[str], env: Mapping[str, str], cwd: Path) -> subprocess.Popen:
        with open(self.log_path(name), "wb") as log:
            process = subprocess.Popen(
                command, env=dict(env), cwd=cwd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT
            )
        self.started[name] = process
        return process

    def log_path(self, name: str) -> Path:
        return self.log_dir / f"{name}.log"

    def log(self, name: str) -> str:
        path = self.log_path(name)
        return path.read_text(errors="replace") if path.is_file() else ""

    def wait_for_log(self, name: str, text: str, timeout_s: float) -> bool:
        """Until ``text`` shows in the log, the process exits, or the time is up."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.log(name):
                return True
            if self.started[name].poll() is not None:
                return text in self.log(name)
            time.sleep(0.5)
        return False

    def stop(self, name: str) -> None:
        """SIGTERM the process and its descendants, SIGKILL what is left after STOP_GRACE_S."""
        process = self.started[name]
        family = [process.pid, *descendants(process.pid)]
        for pid in family:
            _signal(pid, signal.SIGTERM)
        deadline = time.monotonic() + STOP_GRACE_S
        while time.monotonic() < deadline and any(is_alive(pid) for pid in family):
            process.poll()
            time.sleep(0.2)
        for pid in family:
            if is_alive(pid):
                _signal(pid, signal.SIGKILL)
        process.wait(timeout=STOP_GRACE_S)

    def stop_all(self) -> None:
        for name in reversed(list(self.started)):
            self.stop(name)

    def tails(self, lines: int = 40) -> str:
        """The end of every log, for a failure message."""
        parts = []
        for name in self.started:
            tail = "\n".join(self.log(name).splitlines()[-lines:])
            parts.append(f"----- {name} (exit {self.started[name].poll()}) -----\n{tail}")
        return "\n".join(parts)
