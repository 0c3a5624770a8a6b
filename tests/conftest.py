"""Shared fixtures. Physics tests use their own DIRECT clients; nothing touches a global one."""

from __future__ import annotations

import os

import pytest

# Keep the cache of generated assets inside the pytest session when asked (CI keeps the user's).
if os.environ.get("DEVIGRASP_TEST_CACHE"):
    os.environ["DEVIGRASP_CACHE"] = os.environ["DEVIGRASP_TEST_CACHE"]


@pytest.fixture(scope="session")
def robot_description():
    from devigrasp.sim.robot import load_robot_description

    return load_robot_description()
