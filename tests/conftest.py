"""Shared fixtures: every test renders headlessly and keeps its files in a temp dir."""

from __future__ import annotations

import pytest

import s2p_gym  # noqa: F401  (registers the ids)
from s2p_gym.tasks import TASKS


@pytest.fixture(params=sorted(TASKS), ids=sorted(TASKS))
def task_name(request) -> str:
    """Each task of the table in turn."""
    return request.param
