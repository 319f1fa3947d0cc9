"""Evaluation episodes as Ray tasks: on a local Ray instance, or spread over a cluster.

Each episode is one task (one CPU): :func:`policies.evaluate.evaluate` hands :func:`run_on_ray` its
``run_chunk`` and one seed per job, so a cluster balances the load episode by episode, and an episode's record
is the same wherever it runs: it depends only on its seed. Ray is an optional dependency
(``pip install -e ".[cluster]"``), imported only here and only when the ray backend is asked for.

To use a cluster: ``ray start --head`` on one machine, ``ray start --address HEAD:6379`` on the others (each
with this package installed), then ``evaluate(..., backend="ray", address="HEAD:6379")`` or
``pourit evaluate --backend ray --address HEAD:6379`` from any of them.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any


def import_ray() -> Any:
    """The ``ray`` module, or a clear error naming the extra that installs it."""
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError(
            "the ray backend needs Ray, which is not installed: pip install -e \".[cluster]\" (or pip install ray)"
        ) from exc
    return ray


@contextlib.contextmanager
def ray_session(workers: int, address: str | None) -> Iterator[Any]:
    """Connected to Ray for the block: the instance this process already joined, else the cluster at ``address``,
    else a local instance of ``workers`` CPUs (no dashboard, workers' output not forwarded). What it started, it
    shuts down after, so many evaluations in one session (a benchmark table) share one start-up."""
    ray = import_ray()
    started = not ray.is_initialized()
    if started:
        if address is None:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False, configure_logging=False)
        else:
            try:
                ray.init(address=address, log_to_driver=False, configure_logging=False)
            except Exception as exc:  # noqa: BLE001 - Ray raises several types for one meaning: no cluster there
                raise ConnectionError(f"cannot join the Ray cluster at {address!r}: {exc}") from exc
    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def run_on_ray(fn: Callable[[Any], list[Any]], jobs: list[Any], workers: int, address: str | None,
               progress: Callable[[int], None] | None = None) -> list[Any]:
    """``fn(job)`` for each job as a Ray task of one CPU (in a :func:`ray_session`); the returned lists,
    concatenated in the order they finish."""
    with ray_session(workers, address) as ray:
        task = ray.remote(num_cpus=1, max_retries=0)(fn)
        pending = [task.remote(job) for job in jobs]
        results: list[Any] = []
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                chunk = ray.get(ref)
                results.extend(chunk)
                if progress:
                    progress(len(chunk))
        return results
