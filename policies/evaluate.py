"""Run a policy over seeded episodes and summarise the results.

Episodes are independent and seeded (seed, seed+1, ...), so they can be spread
over worker processes, one simulator each, or over Ray tasks on one machine or a
cluster (:mod:`policies.ray_backend`); results come back in seed order and are
identical whatever the number of workers or the backend. :func:`evaluate_cells` runs many evaluations (a
benchmark table's cells) on one pool of workers.

A worker process keeps what it built for the next job (:class:`WorkerCache`): its envs, by (env id, perception,
env kwargs), a few at a time, and one copy of each perception model for all of them, so a worker loads a model
once however many cells it serves. An episode depends on its seed alone (``env.reset(seed=...)`` restores the
world, and the perception's state), not on what the env or the model ran before.

Worker processes start by ``forkserver`` (``spawn`` where there is none), not
``fork``: a process forked from one that has run torch (a learned perception
stepped here) would inherit torch's thread pool dead and hang
(:mod:`perception.torch_threads`). So, as with any ``spawn`` start method, a
script calling :func:`evaluate` with ``workers > 1`` keeps its top-level code
under ``if __name__ == "__main__":``.
"""

from __future__ import annotations

import dataclasses
import inspect
import multiprocessing
import os
import pickle
import sys
import time
from collections import OrderedDict
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

import pourit_gym  # noqa: F401  (registers the env ids)
from pourit_gym.control import DEFAULT_CONTROL_HZ

from .base import Policy
from .failure import CAUSES, FailureTracker
from .scripted import PoseOnlyPourer, PourerConfig, VisualServoPourer
from .statistics import wilson_interval

POLICIES: dict[str, Callable[..., Policy]] = {"pose-only": PoseOnlyPourer, "servo": VisualServoPourer}
BACKENDS: tuple[str, ...] = ("process", "ray")
TIMING_FIELDS: tuple[str, ...] = ("wall_time",)  # the only fields of an EpisodeResult that differ between runs


@dataclass
class EpisodeResult:
    seed: int
    success: bool
    in_target: float
    spilled: float
    poured: float
    request: float
    volume_error: float  # in_target - request, fractions of the initial liquid
    steps: int
    sim_time: float
    wall_time: float
    liquid: str
    source: str
    target: str
    failure: str = ""  # why it failed (policies/failure.py), "" for a success
    diagnostics: dict = field(default_factory=dict)  # the numbers behind ``failure``


def run_episode(env: gym.Env, policy: Policy, seed: int) -> EpisodeResult:
    """One seeded episode of ``policy`` in ``env``, to its end (termination or the time limit)."""
    t0 = time.perf_counter()
    obs, info = env.reset(seed=seed)
    policy.reset()
    tracker = FailureTracker()
    steps = 0
    while True:
        obs, _, terminated, truncated, info = env.step(policy.act(obs))
        tracker.observe(env.unwrapped, info)
        steps += 1
        if terminated or truncated:
            break
    request = float(env.unwrapped.pour_request)
    return EpisodeResult(
        seed=seed,
        success=bool(info["is_success"]),
        in_target=info["in_target"],
        spilled=info["spilled"],
        poured=info["poured"],
        request=request,
        volume_error=info["in_target"] - request,
        steps=steps,
        sim_time=info["time"],
        wall_time=time.perf_counter() - t0,
        liquid=info["liquid"],
        source=info["source"],
        target=info["target"],
        failure=tracker.cause(info, bool(truncated) and not terminated),
        diagnostics=tracker.diagnostics(),
    )


MAX_CACHED_ENVS = 4  # envs a worker keeps (~40 MB each): a table's cells come one after another, so a few suffice


class WorkerCache:
    """What one process has built for its episodes, kept for its next jobs: envs by (env id, perception, env
    kwargs), the ``max_envs`` most recently used (older ones closed), policies by (name, control rate), and one
    copy of each perception model, shared by all its envs (:func:`pourit_gym.perception_adapter.share_models`): a
    model is loaded at most once per process. Its envs run one episode at a time (never two at once), and every
    ``reset`` resets the perception's state, so an episode's record does not depend on what ran before it.
    """

    def __init__(self, max_envs: int = MAX_CACHED_ENVS) -> None:
        self.max_envs = max_envs
        self.envs: OrderedDict[Any, gym.Env] = OrderedDict()
        self.models: dict[str, Any] = {}  # perception key -> the model object every env of this process uses
        self.policies: dict[tuple, Policy] = {}  # by (name, control rate, config overrides)

    def env(self, env_id: str, perception: Any, env_kwargs: dict | None) -> gym.Env:
        from pourit_gym.perception_adapter import share_models

        env_kwargs = env_kwargs or {}
        key = _env_key(env_id, perception, env_kwargs)
        if key in self.envs:
            self.envs.move_to_end(key)
            return self.envs[key]
        with share_models(self.models):
            env = gym.make(env_id, perception=perception, **env_kwargs)
        self.envs[key] = env
        while len(self.envs) > self.max_envs:
            self.envs.popitem(last=False)[1].close()
        return env

    def policy(self, name: str, control_hz: float, config: dict | None = None) -> Policy:
        key = (name, float(control_hz), tuple(sorted((config or {}).items())))
        if key not in self.policies:
            self.policies[key] = make_policy(name, control_hz=control_hz, config=config)
        return self.policies[key]

    def discard(self, env: gym.Env) -> None:
        """Drop (and close) ``env``: after an episode failed in it, its state is not to be trusted."""
        for key in [k for k, e in self.envs.items() if e is env]:
            del self.envs[key]
        env.close()

    def close(self) -> None:
        while self.envs:
            self.envs.popitem()[1].close()


def _env_key(env_id: str, perception: Any, env_kwargs: dict) -> Any:
    """The cache key of an env: its arguments as pickled (what a worker receives), else, for arguments that do not
    pickle (an in-process evaluation's perception object), their identities."""
    try:
        return pickle.dumps((env_id, perception, sorted(env_kwargs.items())))
    except Exception:  # noqa: BLE001 - anything unpicklable: keyed by identity, for this process's lifetime
        return (env_id, id(perception), tuple((k, id(v)) for k, v in sorted(env_kwargs.items())))


_PROCESS_CACHE: WorkerCache | None = None


def worker_cache() -> WorkerCache:
    """This process's :class:`WorkerCache` (a worker process's or a Ray worker's), made on first use."""
    global _PROCESS_CACHE
    if _PROCESS_CACHE is None:
        _PROCESS_CACHE = WorkerCache()
    return _PROCESS_CACHE


def run_chunk(args: tuple) -> list[EpisodeResult]:
    """The episodes of ``seeds``: what a worker process or a Ray task runs, in the env (and with the policy) this
    process built for the same arguments before, else in a new one (:func:`worker_cache`).

    ``args``: (env id, policy name, perception, env kwargs, seeds, torch threads, policy config overrides or None).
    """
    env_id, policy_name, perception, env_kwargs, seeds, threads, policy_config = args
    cache = worker_cache()
    env = cache.env(env_id, perception, env_kwargs)
    if "torch" in sys.modules:  # a learned perception: share the cores between the workers, don't oversubscribe
        sys.modules["torch"].set_num_threads(threads)
    policy = cache.policy(policy_name, env.unwrapped.control_hz, policy_config)
    try:
        return [run_episode(env, policy, s) for s in seeds]
    except BaseException:
        cache.discard(env)
        raise


def _worker_context() -> multiprocessing.context.BaseContext:
    """Fresh worker processes (not forks of this one, which may hold a running torch thread pool)."""
    methods = multiprocessing.get_all_start_methods()
    return multiprocessing.get_context("forkserver" if "forkserver" in methods else "spawn")


def make_policy(name: str, control_hz: float = DEFAULT_CONTROL_HZ, config: dict | None = None) -> Policy:
    """A policy for an env running at ``control_hz`` (``env.unwrapped.control_hz``), by name.

    ``name`` is a registered scripted pourer (:data:`POLICIES`: ``"pose-only"``, ``"servo"``) or a
    ``"package.module:factory"`` entry point: a callable returning a :class:`Policy`, called with
    ``control_hz=`` when it takes that keyword, else with no arguments. An entry point is a string, so it travels
    to worker processes and Ray tasks, and a policy defined outside this package runs with ``workers > 1``.
    ``config``: :class:`PourerConfig` fields that replace its defaults, for a scripted pourer (an A/B run of one
    setting: ``{"bias_gain": 0.5}``); an unknown field, or a config for an entry point, is a ValueError.
    """
    if ":" in name:
        if config:
            raise ValueError(f"a config ({config!r}) is for the scripted pourers, not the entry point {name!r}: "
                             "give the factory its own settings")
        return _policy_from_entry_point(name, control_hz)
    from perception.registry import check_key

    check_key(name, POLICIES, "policy")
    return POLICIES[name](pourer_config(control_hz, config))


def pourer_config(control_hz: float = DEFAULT_CONTROL_HZ, overrides: dict | None = None) -> PourerConfig:
    """The scripted pourers' :class:`PourerConfig` at ``control_hz``, with ``overrides`` replacing its defaults;
    a field that does not exist, or ``control_hz`` among them, is a ValueError naming it."""
    overrides = dict(overrides or {})
    defaults = {f.name: f.default for f in dataclasses.fields(PourerConfig) if f.name != "control_hz"}
    for key, value in overrides.items():
        if key not in defaults:
            raise ValueError(f"PourerConfig has no setting {key!r} (control_hz comes from the env); settings: "
                             f"{', '.join(sorted(defaults))}")
        kind = type(defaults[key])
        number = isinstance(value, (int, float)) and not isinstance(value, bool)
        ok = isinstance(value, bool) if kind is bool else \
            (number and float(value).is_integer()) if kind is int else number and bool(np.isfinite(value))
        if not ok:
            raise ValueError(f"PourerConfig.{key} takes {'a finite number' if kind is float else kind.__name__}, "
                             f"got {value!r}")
        if kind is int:
            overrides[key] = int(value)
    return PourerConfig(control_hz=control_hz, **overrides)


def _policy_from_entry_point(entry_point: str, control_hz: float) -> Policy:
    from perception.registry import load_entry_point

    factory = load_entry_point(entry_point)
    if not callable(factory):
        raise ValueError(f"policy entry point {entry_point!r} names {factory!r}, which is not callable")
    try:
        params = inspect.signature(factory).parameters
    except (TypeError, ValueError):  # a builtin without a signature
        params = {}
    takes_rate = "control_hz" in params or any(p.kind is p.VAR_KEYWORD for p in params.values())
    policy = factory(control_hz=control_hz) if takes_rate else factory()
    if not (callable(getattr(policy, "act", None)) and callable(getattr(policy, "reset", None))):
        raise ValueError(f"policy entry point {entry_point!r} returned {policy!r}, which has no reset() and act(obs)")
    return policy


@dataclass(frozen=True)
class Cell:
    """One evaluation: :func:`evaluate`'s arguments less the workers' (a benchmark table's cell)."""

    env_id: str
    policy: str | Policy
    episodes: int
    seed: int = 0
    perception: Any = "none"
    env_kwargs: dict | None = None
    policy_config: dict | None = None  # PourerConfig overrides for a scripted pourer (:func:`make_policy`)

    @property
    def seeds(self) -> list[int]:
        return list(range(self.seed, self.seed + self.episodes))


def evaluate(
    env_id: str,
    policy: str | Policy,
    episodes: int,
    seed: int = 0,
    perception: Any = "none",
    workers: int = 1,
    env_kwargs: dict | None = None,
    progress: Callable[[int], None] | None = None,
    threads: int | None = None,
    backend: str = "process",
    address: str | None = None,
    policy_config: dict | None = None,
) -> list[EpisodeResult]:
    """Evaluate ``policy``: a registered name or a ``"module:factory"`` entry point (:func:`make_policy`), or a
    Policy object when ``workers == 1``. ``policy_config``: :class:`PourerConfig` settings replacing a scripted
    pourer's defaults (:func:`make_policy`).

    ``threads``: torch threads per process for a learned perception (default: the
    cores shared out between the workers; with one worker, torch's own default).
    ``backend``: ``"process"`` (worker processes on this machine) or ``"ray"`` (one
    Ray task per episode, :mod:`policies.ray_backend`): on a local Ray instance of
    ``workers`` CPUs, started for this call, or on the cluster at ``address``
    (``"HOST:6379"``, or ``"auto"``), or on the instance this process already joined.
    Both give the same records for the same seeds, apart from :data:`TIMING_FIELDS`.
    """
    cell = Cell(env_id, policy, episodes, seed, perception, env_kwargs, policy_config)
    return evaluate_cells([cell], workers, progress, threads, backend, address)[0]


def evaluate_cells(
    cells: list[Cell],
    workers: int = 1,
    progress: Callable[[int], None] | None = None,
    threads: int | None = None,
    backend: str = "process",
    address: str | None = None,
) -> list[list[EpisodeResult]]:
    """Every cell's episodes (a list per cell, in seed order), as :func:`evaluate` gives each, on one pool of
    ``workers`` processes for all of them: one episode a job, so a worker goes on to the next cell's episodes
    while another finishes this cell's, and each worker keeps its envs and models between jobs
    (:class:`WorkerCache`). With one worker the cells run here, sharing the models the same way. On Ray, the
    cells run one after another in one Ray session. The records are those of each cell run alone, whatever the
    number of workers.
    """
    for c in cells:
        if c.episodes < 1:
            raise ValueError(f"episodes must be >= 1, got {c.episodes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    if address is not None and backend != "ray":
        raise ValueError(f"address {address!r} is for the ray backend, not {backend!r}")
    checked: set[tuple[str, str]] = set()
    for c in cells:
        if isinstance(c.policy, str):
            if (c.policy, repr(c.policy_config)) not in checked:
                make_policy(c.policy, config=c.policy_config)  # fail fast on a bad name or setting
                checked.add((c.policy, repr(c.policy_config)))
        elif c.policy_config:
            raise ValueError(f"policy_config {c.policy_config!r} is for a scripted pourer by name, not the Policy "
                             f"object {c.policy!r}")
        elif workers != 1 or backend != "process":
            raise ValueError(f"a Policy object ({c.policy!r}) runs in this process only: pass workers=1 with the "
                             f"process backend (not workers={workers}, backend={backend!r}), or a registered policy "
                             "name or a 'module:factory' entry point")
    if backend == "ray":
        from .ray_backend import ray_session, run_on_ray  # ray only when asked for

        with ray_session(workers, address):
            out = []
            for c in cells:  # a task per episode
                jobs = [(c.env_id, c.policy, c.perception, c.env_kwargs or {}, [s], threads or 1, c.policy_config)
                        for s in c.seeds]
                out.append(sorted(run_on_ray(run_chunk, jobs, workers, address, progress), key=lambda r: r.seed))
            return out
    if workers == 1:
        return _evaluate_here(cells, progress, threads)
    threads = threads or max(1, (os.cpu_count() or 1) // workers)
    jobs = [(i, (c.env_id, c.policy, c.perception, c.env_kwargs or {}, [s], threads, c.policy_config))
            for i, c in enumerate(cells) for s in c.seeds]
    results: list[list[EpisodeResult]] = [[] for _ in cells]
    pool = ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=_worker_context())
    try:
        cell_of = {pool.submit(run_chunk, job): i for i, job in jobs}
        pending = set(cell_of)
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                chunk = future.result()
                results[cell_of[future]].extend(chunk)
                if progress:
                    progress(len(chunk))
    except BaseException:  # Ctrl-C, SIGTERM (pourit raises KeyboardInterrupt for it), a failed episode
        stop_pool(pool)
        raise
    pool.shutdown()
    return [sorted(cell, key=lambda r: r.seed) for cell in results]


def _evaluate_here(cells: list[Cell], progress: Callable[[int], None] | None, threads: int | None
                   ) -> list[list[EpisodeResult]]:
    """The cells in this process, one env each (closed after), the models shared between them."""
    cache = WorkerCache(max_envs=1)
    out = []
    try:
        for c in cells:
            env = cache.env(c.env_id, c.perception, c.env_kwargs)
            pol = cache.policy(c.policy, env.unwrapped.control_hz, c.policy_config) if isinstance(c.policy, str) \
                else c.policy
            if threads is not None and "torch" in sys.modules:
                sys.modules["torch"].set_num_threads(threads)
            results = []
            for s in c.seeds:
                results.append(run_episode(env, pol, s))
                if progress:
                    progress(1)
            out.append(results)
    finally:
        cache.close()
    return out


def stop_pool(pool: ProcessPoolExecutor, grace_s: float = 5.0) -> None:
    """Stop ``pool`` now: queued work cancelled, *running* workers terminated (then killed after ``grace_s``).

    ``shutdown(cancel_futures=True)`` alone waits for the running calls to end, and does not stop them: a SIGTERM
    reaches only the parent (not the process group, as Ctrl-C does), and forkserver workers are the forkserver's
    children, not the parent's, so without this they would go on with their episodes after the parent has gone.
    """
    procs = list((getattr(pool, "_processes", None) or {}).values())
    for proc in procs:
        if proc.is_alive():
            proc.terminate()
    deadline = time.monotonic() + grace_s
    for proc in procs:
        proc.join(max(0.0, deadline - time.monotonic()))
        if proc.is_alive():
            proc.kill()
            proc.join(1.0)
    pool.shutdown(wait=True, cancel_futures=True)


def summarise(results: list[EpisodeResult]) -> dict[str, float]:
    n = len(results)
    k = sum(r.success for r in results)
    lo, hi = wilson_interval(k, n)
    return {
        "episodes": n,
        "success_rate": k / n,
        "ci_low": lo,
        "ci_high": hi,
        "mean_spilled": float(np.mean([r.spilled for r in results])),
        "mean_in_target": float(np.mean([r.in_target for r in results])),
        "mean_abs_volume_error": float(np.mean([abs(r.volume_error) for r in results])),
        "mean_sim_time": float(np.mean([r.sim_time for r in results])),
        "mean_wall_time": float(np.mean([r.wall_time for r in results])),
        "failures": {c: sum(r.failure == c for r in results) for c in CAUSES},
    }


def to_records(results: list[EpisodeResult]) -> list[dict]:
    return [asdict(r) for r in results]
