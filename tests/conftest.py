"""Shared fixtures and the ``--rig-port`` option for tests that need the real rig."""

from __future__ import annotations

import pytest


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--rig-port",
        default=None,
        help="serial port of a real rig; tests marked 'rig' run only with it",
    )


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:  # one port, one test at a time: all on one test worker
        if "rig" in item.keywords:
            item.add_marker(pytest.mark.xdist_group("rig"))
    if config.getoption("--rig-port"):
        return
    skip = pytest.mark.skip(reason="needs the real rig: pass --rig-port /dev/ttyUSB0")
    for item in items:
        if "rig" in item.keywords:
            item.add_marker(skip)
