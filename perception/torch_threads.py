"""Keep torch's CPU thread pool safe under ``fork``.

Torch's CPU kernels run on an OpenMP thread pool, started by the first multi-threaded op. GNU libgomp is not
fork-safe: a child forked after the pool started inherits the pool's bookkeeping but not its threads, and its
first multi-threaded op waits for them forever. That is how ``gym.make_vec(..., vectorization_mode="async",
perception="pourit")`` hung: Gymnasium builds a throwaway env in the parent (which loaded the model) and then
forks the workers.

Two rules keep every process safe, whatever start method its parent uses:

* :func:`single_threaded` around work done where no prediction is needed yet (building and loading a model), so
  that building an env never starts the pool in a process that may fork afterwards;
* :func:`fork_guard` before each prediction: in a process forked from one whose pool was running, torch gets one
  thread (the rule PyTorch's own ``DataLoader`` workers follow), since more would hang.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator

import torch

_pool_pid: int | None = None  # the process whose thread pool this module may have started


@contextlib.contextmanager
def single_threaded() -> Iterator[None]:
    """Run the block on one thread, so it does not start the OpenMP pool (restoring the thread count after)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def fork_guard() -> None:
    """Before a (possibly multi-threaded) torch op: one thread if this process was forked from one whose pool ran."""
    global _pool_pid
    pid = os.getpid()
    if _pool_pid is not None and _pool_pid != pid:
        torch.set_num_threads(1)  # the inherited pool is dead: more threads would wait for it forever
    _pool_pid = pid
