"""Joining JAX's multi-process runtime from the environment, with bounded failure.

`initialize()` is called by `train.py`, `sim.sweep` and `sim.compare` before any JAX
computation. It does nothing unless the environment asks for several processes:
`HRG_DISTRIBUTED=1` (the coordinator, process count and id then come from JAX's cluster
detection, e.g. SLURM, or from the variables below) or `JAX_NUM_PROCESSES` > 1 with
`JAX_COORDINATOR_ADDRESS=host:port` and `JAX_PROCESS_ID`. Process 0 runs the coordinator.

Failure is bounded: a coordinator that cannot be reached (or a peer that never starts)
raises `DistributedError` after `HRG_DISTRIBUTED_TIMEOUT` seconds; a peer that dies
mid-run is noticed by the coordination service within `HRG_DISTRIBUTED_HEARTBEAT` seconds
and the survivors stop with an error instead of waiting for it.
"""
from __future__ import annotations

import os
import socket
import sys
import time
from collections.abc import Mapping

import jax

TIMEOUT_ENV = "HRG_DISTRIBUTED_TIMEOUT"  # s to reach the coordinator and every peer (JAX: 300)
HEARTBEAT_ENV = "HRG_DISTRIBUTED_HEARTBEAT"  # s without a heartbeat before a peer counts as dead (JAX: 100)
DEFAULT_TIMEOUT_S = 300
DEFAULT_HEARTBEAT_S = 100


class DistributedError(RuntimeError):
    """The multi-process runtime could not be joined (coordinator unreachable, bad settings)."""


def _int_env(environ: Mapping[str, str], name: str) -> int | None:
    text = environ.get(name)
    if text is None or text == "":
        return None
    try:
        return int(text)
    except ValueError:
        raise DistributedError(f"{name}={text!r}: expected an integer") from None


def requested(environ: Mapping[str, str] = os.environ) -> bool:
    """True when the environment asks for several processes."""
    return environ.get("HRG_DISTRIBUTED") == "1" or (_int_env(environ, "JAX_NUM_PROCESSES") or 1) > 1


def initialize(environ: Mapping[str, str] = os.environ) -> int:
    """Join the multi-process runtime if the environment asks for it; returns the process count."""
    if not requested(environ):
        return jax.process_count()
    if jax.distributed.is_initialized():
        return jax.process_count()
    address = environ.get("JAX_COORDINATOR_ADDRESS")
    count, pid = _int_env(environ, "JAX_NUM_PROCESSES"), _int_env(environ, "JAX_PROCESS_ID")
    timeout = _int_env(environ, TIMEOUT_ENV) or DEFAULT_TIMEOUT_S
    heartbeat = _int_env(environ, HEARTBEAT_ENV) or DEFAULT_HEARTBEAT_S
    where = f"process {'?' if pid is None else pid} of {'?' if count is None else count}"
    if address and pid:  # fail in Python, with a clear message, before XLA aborts on a missing coordinator
        _wait_for(address, timeout, where)
    print(f"[distributed] {where}: joining the coordinator at {address or '(cluster detection)'} "
          f"(timeout {timeout} s, heartbeat {heartbeat} s)", file=sys.stderr, flush=True)
    try:
        jax.distributed.initialize(address, count, pid, initialization_timeout=timeout,
                                   heartbeat_timeout_seconds=heartbeat, shutdown_timeout_seconds=timeout)
    except Exception as err:  # noqa: BLE001  (XLA raises several types; all mean the same here)
        raise DistributedError(
            f"{where}: could not join the JAX coordinator at {address or '(cluster detection)'} within "
            f"{timeout} s ({type(err).__name__}: {str(err).strip()[:300]}). Start every process with the same "
            "JAX_COORDINATOR_ADDRESS (a host:port of process 0 that all hosts can reach) and JAX_NUM_PROCESSES, "
            f"and each with its own JAX_PROCESS_ID; {TIMEOUT_ENV} sets the wait.") from err
    if jax.default_backend() == "cpu":
        # with the persistent compilation cache, a multi-process CPU program read back from it
        # hung in its first gloo all-reduce (jax 0.12.1); compile afresh (cheap on CPU)
        jax.config.update("jax_enable_compilation_cache", False)
    return jax.process_count()


def _wait_for(address: str, timeout_s: float, where: str) -> None:
    """Poll a TCP connection to host:port until it opens; DistributedError after timeout_s."""
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise DistributedError(f"JAX_COORDINATOR_ADDRESS={address!r}: expected host:port")
    end = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection((host.strip("[]"), int(port)), timeout=1.0).close()
            return
        except OSError as err:
            if time.monotonic() >= end:
                raise DistributedError(
                    f"{where}: the JAX coordinator at {address} cannot be reached after {timeout_s:g} s ({err}). "
                    "Is process 0 running, and is the address one this host can reach? "
                    f"{TIMEOUT_ENV} sets the wait.") from None
            time.sleep(0.25)


def is_main() -> bool:
    """True on the process that writes shared files (process 0)."""
    return jax.process_index() == 0


def agree(value: int) -> int:
    """Process 0's `value` on every process (decisions that must not diverge, e.g. 'cell done')."""
    if jax.process_count() == 1:
        return value
    from jax.experimental import multihost_utils

    return int(multihost_utils.broadcast_one_to_all(jax.numpy.int32(value)))
