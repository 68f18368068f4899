"""A study's flights as Ray tasks on an existing cluster (``ibvs-sitl sweep --cluster ADDRESS``).

``address`` is what :func:`ray.init` takes: ``auto`` (the cluster this host is a node of: ``ray
start`` ran here), ``HOST:PORT`` (the head's GCS, also from a node only: a driver needs a raylet
beside it), ``ray://HOST:10001`` (Ray Client, from anywhere), or None to read ``RAY_ADDRESS``.

Each flight is one task of one CPU; a task whose worker dies (a killed process, a lost node) is
retried elsewhere up to ``max_retries`` times by Ray itself, and a flight that raises is a failed
row made by :func:`~ibvs_sitl.study.fly`, so neither loses the study. Rows
come back as they finish; closing the iterator (Ctrl-C) cancels the flights not done yet.
Workers import the project: install it on every node (the project's image does).
"""

from __future__ import annotations

import os
import socket
import time
from typing import Iterable, Iterator

from ibvs_sitl.study import Flight, failed_row, fly

__all__ = ["ClusterUnavailable", "flights_on_cluster"]

_WAIT_S = 0.5
"""How long one wait for finished flights lasts (s, wall): the progress line's refresh."""


class ClusterUnavailable(RuntimeError):
    """Ray is not installed, or no cluster answers at the address; the message says which."""


def _ray():
    try:
        import ray
    except ImportError:
        raise ClusterUnavailable("--cluster needs Ray, an optional extra: pip install 'ibvs-companion[cluster]'") from None
    return ray


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """A HOST:PORT or ray://HOST:PORT address must take a TCP connection: Ray itself would wait
    minutes on a wrong one, saying little."""
    if address == "auto":
        return
    host, _, port = address.removeprefix("ray://").rpartition(":")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except ValueError:
        raise ClusterUnavailable(f"--cluster {address}: expected auto, HOST:PORT or ray://HOST:PORT") from None
    except OSError as exc:
        raise ClusterUnavailable(f"--cluster {address}: nothing answers there ({exc.strerror or exc}); "
                                 f"is a Ray head running (ray start --head --port {port})?") from None


_CLIENT_ATTEMPTS = 3
"""Ray Client's proxy sometimes fails to start a client's server on a busy head ("Starting Ray
client server failed", two connections in five with Ray 2.61 here): the connection is tried
again, after a pause, this many times in all."""


def _connect(ray, address: str) -> None:
    for attempt in range(1, _CLIENT_ATTEMPTS + 1):
        try:
            ray.init(address=address, log_to_driver=False, logging_level="ERROR", configure_logging=True)
            return
        except (ConnectionError, RuntimeError, ValueError) as exc:
            ray.shutdown()
            if address.startswith("ray://") and attempt < _CLIENT_ATTEMPTS and "client server failed" in str(exc):
                time.sleep(2.0 * attempt)
                continue
            hint = ("" if address == "auto" or address.startswith("ray://") else
                    f"; HOST:PORT works from a node of the cluster (after ray start --address {address}), from anywhere "
                    f"else give ray://{address.rpartition(':')[0]}:10001 (Ray Client)")
            raise ClusterUnavailable(f"--cluster {address}: no Ray cluster answers there ({exc}){hint}") from exc


def flights_on_cluster(flights: Iterable[Flight], address: str | None, max_retries: int = 3) -> Iterator[dict | None]:
    """Each flight's row as it finishes (None now and then while none does, for the progress)."""
    ray = _ray()
    address = address or os.environ.get("RAY_ADDRESS")
    if not address:
        raise ClusterUnavailable("--cluster without an address needs RAY_ADDRESS (or give auto, HOST:PORT, ray://HOST:10001)")
    _check_reachable(address)
    _connect(ray, address)
    pending: dict = {}
    try:
        task = ray.remote(num_cpus=1, max_retries=max_retries, scheduling_strategy="SPREAD")(fly)
        pending = {task.remote(f): f for f in flights}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=_WAIT_S)
            for ref in done:
                flight = pending.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - its retries spent: a failed row
                    yield failed_row(flight, f"lost on the cluster after {max_retries} retries: {type(exc).__name__}: {exc}")
            if not done:
                yield None
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
        ray.shutdown()
