"""Shared test setup: DDS on loopback only, and a ROS domain id unique to each test that asks."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from softarm_ros.rosenv import local_ros_env

REPO = Path(__file__).resolve().parent.parent

# Before anything imports rclpy: loopback discovery and a domain held by this run.
local_ros_env()
os.environ.setdefault("AMENT_PREFIX_PATH", str(Path(os.sys.prefix)))


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--run-long", action="store_true", help="also run tests marked long")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", "long: long physics runs (make long), not in make test")


# Tests whose timing thresholds (latency p99, reconnect deadlines, replay pacing) failed on this shared 2-core
# machine while other work loaded it; they run in `make long` until they are made robust to load.
LOAD_SENSITIVE: set[str] = set()  # none at present


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if item.originalname in LOAD_SENSITIVE:
            item.add_marker(pytest.mark.long)
    if config.getoption("--run-long"):
        return
    skip = pytest.mark.skip(reason="long run: use make long")
    for item in items:
        if "long" in item.keywords:
            item.add_marker(skip)


@pytest.fixture
def ros_domain() -> dict[str, str]:
    """An environment for subprocesses with loopback DDS and a fresh domain id of their own."""
    env = dict(os.environ)
    local_ros_env(env, new_domain=True)
    return env


@pytest.fixture
def repo() -> Path:
    """The source tree (scenario files, config) of this checkout."""
    return REPO
