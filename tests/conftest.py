"""Every test carries the marker of its tier, given by its folder: tests/unit -> `unit`,
tests/bus -> `bus`, tests/fault -> `fault` (registered in pyproject.toml). So `pytest -m unit`
selects a tier whatever path it is given, and no test can be left without one: a test file
outside the three folders is a usage error."""

from __future__ import annotations

from pathlib import Path

import pytest

TIERS = ("unit", "bus", "fault")
TESTS = Path(__file__).resolve().parent


def tier_of(path: Path) -> str:
    """The tier of a test file: the folder under tests/ that holds it."""
    try:
        parts = path.resolve().relative_to(TESTS).parts
    except ValueError:  # not under tests/ at all
        parts = ()
    if len(parts) < 2 or parts[0] not in TIERS:
        raise pytest.UsageError(f"{path}: a test belongs in tests/unit, tests/bus or "
                                "tests/fault (its tier)")
    return parts[0]


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        item.add_marker(tier_of(item.path))
