"""Device selection shared by clients, the server's evaluator and the benchmark, and what a device can do."""

from __future__ import annotations

import contextlib
import ctypes
import os
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import torch

BF16_EMULATED = (
    "warning: precision bf16 on a device without native bfloat16 (a CPU without AVX512-BF16 or AMX): "
    "its matmuls run emulated, many times slower than fp32"
)


# glibc's mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD = 32 << 20  # glibc's own ceiling for its dynamic threshold on 64-bit
_TRIM_THRESHOLD = 1 << 30


class DeviceError(ValueError):
    """The requested device is not on this host."""


def training_device(requested: str) -> torch.device:
    """``auto`` takes CUDA when present; asking for ``cuda`` without one is an error, not a silent fallback."""
    if requested == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if requested == "cuda" and not torch.cuda.is_available():
        raise DeviceError("config field 'device' = 'cuda' but no CUDA device is available; use 'cpu' or 'auto'")
    return torch.device(requested)


def has_native_bf16(device: torch.device) -> bool:
    """Whether bfloat16 matmuls run in hardware: on a CPU without AVX512-BF16 or AMX, oneDNN emulates them
    (measured on an AVX2-only AMD EPYC: 1.2 GFLOP/s against fp32's 86 at 256^3)."""
    if device.type == "cuda":
        return torch.cuda.is_bf16_supported()
    return torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()


def processor_name(device: torch.device) -> str:
    """The chip a measurement ran on, so that figures from different machines are not compared unawares."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    cpuinfo = Path("/proc/cpuinfo")
    lines = cpuinfo.read_text().splitlines() if cpuinfo.is_file() else []
    model = next((line.split(":", 1)[1].strip() for line in lines if line.startswith("model name")), "unknown CPU")
    return f"{model} ({torch.backends.cpu.get_cpu_capability()})"


def retain_freed_memory() -> bool:
    """Have glibc's malloc keep freed blocks of up to 32 MB for reuse instead of unmapping them.

    The batched learner's activations and gradients are [2C, 256, 256] float32 tensors (5 MB at C = 10), freed
    and allocated again every step. By default glibc serves them with fresh mmaps or trims them off its heap,
    so every step page-faults them in again (docs/performance.md, "Freed memory retained", has the measurements). Both
    settings are needed: an explicit trim threshold alone turns off glibc's dynamic mmap threshold. Returns
    whether the C library took both (False off glibc); idempotent.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except AttributeError:  # not glibc
        return False
    return bool(mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)) and bool(mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD))


@contextlib.contextmanager
def subnormals_flushed() -> Iterator[bool]:
    """Within it the CPU treats subnormal floats (below 1.2e-38 in float32) as zero; yields whether it took.

    Long training drives some values there (the Adam moments of a ReLU unit that no longer fires decay
    geometrically), and the CPU computes on subnormals through a slow path: ten bf16 clients fell from 555 to
    414 client steps/s over 16,000 steps without this, and stayed at 518-592 with it (docs/performance.md, "Subnormals
    flushed"). The learners train inside it; outside it the process keeps IEEE arithmetic, which the
    server's aggregation needs (its weights may be subnormal, and numpy shares the CPU's mode). Also a decorator.
    """
    took = bool(torch.set_flush_denormal(True))
    try:
        yield took
    finally:
        if took:
            torch.set_flush_denormal(False)  # the process default


@contextlib.contextmanager
def torch_threads(threads: int) -> Iterator[None]:
    """Within it torch computes on ``threads`` CPU threads; after it, on the number it had before."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(before)


class ThreadBudget:
    """How many CPU threads the batched engine's next round should use: the requested number, fewer while other
    processes keep this host's cores busy.

    Its threads meet at a barrier at every parallel operation, so one thread that the kernel has given to another
    process stalls all of them: with 2 threads beside one busy process a 10-client bench fell from 80.4 client
    steps/s (1 thread) to 12.9. So each call measures the CPU time every other process used since the last call
    (all busy CPU time in /proc/stat less this process's own) and leaves that many cores to them. Where /proc/stat
    is absent it always gives the requested number.
    """

    def __init__(
        self,
        requested: int,
        cores: int | None = None,
        cpu_seconds: Callable[[], tuple[float, float] | None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.requested = requested
        self.cores = cores or os.cpu_count() or 1
        self.cpu_seconds, self.clock = cpu_seconds or _cpu_seconds, clock
        self.last = self.cpu_seconds()
        self.last_wall = self.clock()
        self.decided: int | None = None  # the last answer, for a call that comes too soon to measure again

    def threads(self, minimum_window_s: float = 0.2) -> int:
        """Threads for the work that follows, from the other processes' load since the last call (at least
        ``minimum_window_s`` of it: the first call waits that long; a later one that soon keeps the last answer,
        measured a moment ago)."""
        waited = self.clock() - self.last_wall
        if waited < minimum_window_s and self.decided is not None:
            return self.decided
        if waited < minimum_window_s:
            time.sleep(minimum_window_s - waited)
        now, now_wall = self.cpu_seconds(), self.clock()
        if now is None or self.last is None:
            return self.requested
        return self._threads_since_last(now, now_wall)

    def poll(self, minimum_window_s: float = 1.0) -> int | None:
        """The same, between the steps of a round, which it never delays: None (keep the threads) until at least
        ``minimum_window_s`` has passed since the last call. A neighbour that starts mid-round so costs a few
        steps at a stalled barrier, not the rest of the round."""
        if self.clock() - self.last_wall < minimum_window_s:
            return None
        now, now_wall = self.cpu_seconds(), self.clock()
        if now is None or self.last is None:
            return None
        return self._threads_since_last(now, now_wall)

    def _threads_since_last(self, now: tuple[float, float], now_wall: float) -> int:
        assert self.last is not None
        (busy, own), (last_busy, last_own) = now, self.last
        others = max(0.0, (busy - last_busy) - (own - last_own)) / max(now_wall - self.last_wall, 1e-6)
        self.last, self.last_wall = now, now_wall
        self.decided = max(1, min(self.requested, round(self.cores - others)))
        return self.decided


def _cpu_seconds() -> tuple[float, float] | None:
    """(busy CPU seconds of every process on the host, this process's own CPU seconds), or None off Linux."""
    try:
        fields = Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
    except OSError:
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(value) for value in fields[:8])
    own = os.times()
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK"), own.user + own.system
