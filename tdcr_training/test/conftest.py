"""Fixtures of the training tests: one torch thread, and episode splits built once per session."""

import pytest
import torch

from tdcr_testing.episodes import linear_episodes, plant_episodes
from tdcr_testing.fixtures import launch_node, ros_context, ros_domain_id, ros_env  # noqa: F401 (fixtures)


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def linear_splits():
    return {"train": linear_episodes(4, 300, seed=0), "test": linear_episodes(2, 200, seed=1)}


@pytest.fixture(scope="session")
def plant_splits():
    return {"train": plant_episodes(3, 400, seed=0), "test": plant_episodes(1, 300, seed=10)}
