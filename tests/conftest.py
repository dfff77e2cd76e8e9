"""Shared fixtures."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from tests.golden import machine_line
from tests.helpers import Children


def pytest_report_header(config: pytest.Config) -> str:
    # The goldens compare floats within tolerances that hold across CPUs; which kernels ran is
    # still the first thing to know when a numeric test fails on one machine only.
    return machine_line()


@pytest.fixture
def children() -> Iterator[Children]:
    c = Children()
    try:
        yield c
    finally:
        c.close()
