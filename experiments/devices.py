"""The devices a run's seeds spread over: `--devices` and `jax.distributed` for the CLI.

On a CPU, N devices are N XLA host devices (`--xla_force_host_platform_device_count`),
which must be set before JAX starts its backend; `configure` does that, joins the other
processes of a multi-process run, and returns the seed mesh (`fish_jax.sharding`).
"""
from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import sys
import time

HOST_COUNT_FLAG = "--xla_force_host_platform_device_count"


class DeviceError(ValueError):
    """Devices or processes that a run asked for and cannot have."""


def cpu_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _backend_started() -> bool:
    from jax._src import xla_bridge
    return xla_bridge.backends_are_initialized()


def _set_host_device_count(n: int) -> None:
    flags = re.sub(rf"{HOST_COUNT_FLAG}=\d+", "", os.environ.get("XLA_FLAGS", "")).split()
    os.environ["XLA_FLAGS"] = " ".join(flags + [f"{HOST_COUNT_FLAG}={n}"])


def join_processes(coordinator: str, num_processes: int, process_id: int, timeout_s: int) -> None:
    """`jax.distributed.initialize` on CPU with gloo collectives; a DeviceError naming the
    coordinator when it cannot be reached within `timeout_s`."""
    import jax
    if not 0 <= process_id < num_processes:
        raise DeviceError(f"--process-id {process_id} is outside 0..{num_processes - 1} (--num-processes {num_processes})")
    if not coordinator:
        raise DeviceError(f"--num-processes {num_processes} needs --coordinator HOST:PORT")
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit():
        raise DeviceError(f"--coordinator must be HOST:PORT, got {coordinator!r}")
    # XLA aborts the process when the coordinator cannot be reached: look first.
    if process_id == 0:
        with socket.socket() as sock:
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind(("" if host in ("0.0.0.0", "[::]") else host, int(port)))
            except OSError as e:
                raise DeviceError(f"process 0 cannot serve as the coordinator at {coordinator} ({e.strerror})") from None
    else:
        deadline = time.time() + timeout_s
        while True:
            try:
                socket.create_connection((host, int(port)), timeout=1).close()
                break
            except OSError:
                if time.time() > deadline:
                    raise DeviceError(f"process {process_id} of {num_processes} could not reach the coordinator at "
                                      f"{coordinator} within {timeout_s} s") from None
                time.sleep(0.25)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    try:
        jax.distributed.initialize(coordinator, num_processes, process_id, initialization_timeout=timeout_s)
    except Exception as e:  # noqa: BLE001 - XLA raises several kinds; all mean the same here
        first = str(e).strip().splitlines()[0][:160] if str(e).strip() else type(e).__name__
        raise DeviceError(f"process {process_id} of {num_processes} could not join the coordinator at "
                          f"{coordinator} within {timeout_s} s ({first})") from None


def configure(devices: int | None = None, coordinator: str | None = None, num_processes: int = 1,
              process_id: int = 0, timeout_s: int = 60):
    """Start JAX with `devices` per process (None: every GPU, or one host device per CPU
    core unless XLA_FLAGS sets their count) and, with `num_processes` > 1, join the other processes; returns the seed mesh
    over every process's chosen devices. Raises DeviceError before anything is written."""
    if devices is not None and devices < 1:
        raise DeviceError(f"--devices must be >= 1, got {devices}")
    fresh = not _backend_started()
    if fresh:
        if devices or HOST_COUNT_FLAG not in os.environ.get("XLA_FLAGS", ""):  # an explicit flag stays
            _set_host_device_count(devices or cpu_cores())  # read by the CPU backend only
        if num_processes > 1:
            join_processes(coordinator, num_processes, process_id, timeout_s)
    elif num_processes > 1:
        raise DeviceError("--num-processes > 1 needs a fresh process: JAX has already started in this one")
    import jax
    from fish_jax.sharding import seed_mesh
    local = jax.local_devices()
    if jax.process_count() > 1:  # JAX's default device is process 0's, which another cannot touch
        jax.config.update("jax_default_device", local[0])
    cpu = local[0].platform == "cpu"
    n = devices or len(local)
    if cpu and fresh and n > cpu_cores():
        raise DeviceError(f"--devices {n}: this CPU has {cpu_cores()} cores (one host device each)")
    if n > len(local):
        raise DeviceError(f"--devices {n}: JAX started in this process with {len(local)} host device(s); "
                          "the count is fixed when it starts" if cpu else
                          f"--devices {n}: this process has {len(local)} {local[0].platform} device(s)")
    by_process = {}  # every process takes its first n devices (all are given the same flags)
    for d in sorted(jax.devices(), key=lambda d: (d.process_index, d.id)):
        by_process.setdefault(d.process_index, []).append(d)
    return seed_mesh([d for ds in by_process.values() for d in ds[:n]])


def is_primary() -> bool:
    """Whether this process writes the run's outputs (process 0)."""
    import jax
    return jax.process_index() == 0


def barrier(name: str) -> None:
    """Every process waits here for the others (nothing on one process)."""
    import jax
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        multihost_utils.sync_global_devices(name)


@contextlib.contextmanager
def interrupts_deferred(note: str):
    """Ctrl-C inside the block is held until its end (a process that exits while XLA runs a
    program aborts), then `note` is printed and KeyboardInterrupt raised."""
    got = []
    try:
        old = signal.signal(signal.SIGINT, lambda *_: got.append(True))
    except ValueError:  # not the main thread: nothing to defer
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)
    if got:
        sys.stderr.write(note + "\n")
        raise KeyboardInterrupt
