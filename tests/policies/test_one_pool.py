"""The benchmark table on one worker pool: the same records as each cell run alone, no frames rendered for rows
that read no image, and each perception model loaded once per process."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from policies import evaluate as ev
from policies.evaluate import TIMING_FIELDS, Cell, WorkerCache, evaluate, evaluate_cells, make_policy, run_episode

STATIC, LINEAR = "PourIt/PourStatic-v0", "PourIt/PourLinear-v0"
SHORT = {"max_episode_steps": 60}  # 6 s of an episode: the pour is on, the records differ by seed


def _without_timing(records: list[dict]) -> list[str]:
    """As JSON (so NaN equals NaN), timing left out."""
    return [json.dumps({k: v for k, v in r.items() if k not in TIMING_FIELDS}, sort_keys=True) for r in records]


def _table_on_one_pool_and_cell_by_cell(monkeypatch, methods, motions, episodes, env_kwargs):
    from benchmarks.pouring_success import METHODS, MOTIONS, run_table

    pools = []

    class CountedPool(ev.ProcessPoolExecutor):
        def __init__(self, *args, **kwargs):
            pools.append(kwargs.get("max_workers"))
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(ev, "ProcessPoolExecutor", CountedPool)
    _, records = run_table(methods, motions, episodes=episodes, seed=5, workers=2, env_kwargs=env_kwargs)
    assert pools == [2]  # one pool for every cell
    alone = []
    for m in methods:
        for s in motions:
            spec = METHODS[m]
            res = evaluate(MOTIONS[s], spec.policy, episodes, seed=5, perception=spec.perception, workers=1,
                           env_kwargs=env_kwargs)
            alone += [{"method": m, "motion": s, **r} for r in ev.to_records(res)]
    assert [(r["method"], r["motion"], r["seed"]) for r in records] == [
        (m, s, 5 + i) for m in methods for s in motions for i in range(episodes)]
    assert _without_timing(records) == _without_timing(alone)
    assert len({r["in_target"] for r in records}) > 1  # the episodes poured, and not alike


@pytest.mark.slow  # CI's 15-minute budget: run with --runslow
def test_one_pool_gives_the_records_of_each_cell_alone(monkeypatch):
    _table_on_one_pool_and_cell_by_cell(monkeypatch, ["pose-only", "true-distance"], ["static"], 2, SHORT)


@pytest.mark.slow
def test_one_pool_gives_the_records_of_each_cell_alone_with_images(monkeypatch):
    _table_on_one_pool_and_cell_by_cell(monkeypatch, ["pose-only", "oracle", "true-distance"], ["static", "linear"],
                                        2, None)


class _CountingRender:
    """Counts the frames rendered: the scene pass that every frame needs, a full one (``render``) or the oracle's
    mask alone (``render_liquid_mask``)."""

    def __init__(self, monkeypatch):
        from pourit_gym.renderer import LayeredRenderer

        self.calls = 0
        original = LayeredRenderer.render_scene

        def render_scene(renderer, *args, **kwargs):
            self.calls += 1
            return original(renderer, *args, **kwargs)

        monkeypatch.setattr(LayeredRenderer, "render_scene", render_scene)


@pytest.mark.parametrize("policy, perception", [("pose-only", "none"), ("servo", "true-distance")])
def test_rows_that_read_no_image_render_no_frame(monkeypatch, policy, perception):
    renders = _CountingRender(monkeypatch)
    env = gym.make(STATIC, perception=perception, max_episode_steps=30)
    try:
        res = run_episode(env, make_policy(policy, control_hz=env.unwrapped.control_hz), seed=0)
    finally:
        env.close()
    assert res.steps == 30 and renders.calls == 0


def test_the_render_counter_counts_an_image_rows_frames(monkeypatch):
    renders = _CountingRender(monkeypatch)
    env = gym.make(STATIC, perception="oracle", max_episode_steps=2)
    try:
        run_episode(env, make_policy("pose-only"), seed=0)
    finally:
        env.close()
    assert renders.calls == 3  # reset and each step: one frame each


class _FakeSegmenter:
    """A cheap stand-in for a learned model: an empty mask, and a count of how many were made."""

    made = 0

    def __init__(self) -> None:
        type(self).made += 1

    def predict(self, rgb: np.ndarray) -> np.ndarray:
        return np.zeros(rgb.shape[:2], bool)


@pytest.fixture
def fake_model(monkeypatch):
    import pourit_gym.perception_adapter as adapter

    _FakeSegmenter.made = 0
    monkeypatch.setattr(adapter, "make_perception", lambda name: _FakeSegmenter())
    return _FakeSegmenter


def test_a_worker_loads_each_model_once_across_cells(fake_model, monkeypatch):
    monkeypatch.setattr(ev, "_PROCESS_CACHE", None)  # this test's own worker cache, closed after
    try:
        for env_id in (STATIC, LINEAR, STATIC):
            (r,) = ev.run_chunk((env_id, "pose-only", "flow", {"max_episode_steps": 2}, [0], 1, None))
            assert r.steps == 2
        cache = ev.worker_cache()
        assert fake_model.made == 1 and len(cache.envs) == 2  # one model for both envs; an env per cell, kept
        models = {id(e.unwrapped.perception.model) for e in cache.envs.values()}
        assert models == {id(cache.models["flow"])}
    finally:
        ev.worker_cache().close()
    gym.make(STATIC, perception="flow").close()  # outside a worker cache, an env loads its own, as before
    assert fake_model.made == 2


def test_the_worker_cache_keeps_few_envs_and_closes_the_rest(fake_model):
    cache = WorkerCache(max_envs=1)
    try:
        first = cache.env(STATIC, "flow", {})
        assert cache.env(STATIC, "flow", {}) is first
        second = cache.env(LINEAR, "flow", {})
        assert first.unwrapped.sim is None and second.unwrapped.sim is not None  # the older one closed
        assert list(cache.envs.values()) == [second] and fake_model.made == 1
    finally:
        cache.close()
    assert second.unwrapped.sim is None


def test_cells_run_here_share_the_model_and_keep_the_order(fake_model):
    cells = [Cell(STATIC, "pose-only", 2, seed=3, perception="flow", env_kwargs={"max_episode_steps": 2}),
             Cell(LINEAR, "pose-only", 1, seed=7, perception="flow", env_kwargs={"max_episode_steps": 2})]
    done = []
    out = evaluate_cells(cells, workers=1, progress=done.append)
    assert [[r.seed for r in res] for res in out] == [[3, 4], [7]] and done == [1, 1, 1]
    assert fake_model.made == 1
