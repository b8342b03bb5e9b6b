"""The test tiers: every test is marked with the tier of its folder (tests/conftest.py)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import pytest

TESTS = Path(__file__).resolve().parents[1]


def _hook() -> ModuleType:
    """tests/conftest.py, loaded under a name of its own (pytest loaded it as `conftest`)."""
    spec = importlib.util.spec_from_file_location("tiers_conftest", TESTS / "conftest.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_this_test_carries_the_unit_marker_only(request: pytest.FixtureRequest) -> None:
    assert [m.name for m in request.node.iter_markers() if m.name in ("unit", "bus", "fault")
            ] == ["unit"]


def test_the_tier_is_the_folder_and_a_test_outside_them_is_refused() -> None:
    hook = _hook()
    for tier in ("unit", "bus", "fault"):
        assert hook.tier_of(TESTS / tier / "test_x.py") == tier
    for stray in (TESTS / "test_x.py", TESTS / "perf" / "test_x.py", Path("/tmp/test_x.py")):
        with pytest.raises(pytest.UsageError, match="a test belongs in tests/unit"):
            hook.tier_of(stray)
