"""Shared fixtures, built once per session: the small dataset and ready envs.

Tests that need their own env state reset these envs with their own seed: an
episode is a function of its seed alone (the env builds its world once and
restores it on reset), which the env tests check.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.helpers import EXACT_POSES, make_small_dataset


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="also run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``--small`` dataset (24/8/8/8 images), collected with 2 workers. Read-only: copy it to break it."""
    return make_small_dataset(tmp_path_factory.mktemp("small_w2"), workers=2)


@pytest.fixture(scope="session")
def small_dataset_extras(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small dataset with two hard negatives and two onset positives per train pour (the small preset makes
    neither), collected with 2 workers: one collect for both extras' tests. Read-only: copy it to break it."""
    from policies import PoseOnlyPourer
    from pourit_gym.collect import CollectConfig, collect

    out = tmp_path_factory.mktemp("small_extras")
    collect(out, CollectConfig.small(hard_negatives_per_episode=2, onset_positives_per_episode=2),
            driver=PoseOnlyPourer, workers=2)
    return out


@pytest.fixture(scope="session")
def exact_env():
    """A Static env with exact pose estimates and no perception (reset it with your seed)."""
    from pourit_gym.env import PourEnv

    env = PourEnv(perception="none", pose_noise=EXACT_POSES)
    yield env
    env.close()


@pytest.fixture(scope="session")
def oracle_env():
    """A Static env with the default pose stub and ground-truth-mask perception."""
    from pourit_gym.env import PourEnv

    env = PourEnv(perception="oracle")
    yield env
    env.close()
