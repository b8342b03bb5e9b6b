"""SPEC.md is generated from the tables and cannot drift from them."""

from __future__ import annotations

import itertools
import subprocess
import sys
from pathlib import Path

import pytest

from handarm.protocol import keys, spec
from handarm.protocol import messages as m
from handarm.protocol.schema import HEADER

SPEC = Path(__file__).resolve().parents[2] / "protocol" / "SPEC.md"
REGENERATE = "python -m handarm.protocol.spec > protocol/SPEC.md"


@pytest.fixture(scope="module")
def text() -> str:
    return spec.render()


def test_committed_spec_is_the_generated_one(text: str) -> None:
    assert SPEC.exists(), f"protocol/SPEC.md is missing: run `{REGENERATE}`"
    committed = SPEC.read_text(encoding="utf-8")
    if committed != text:
        old, new = committed.splitlines(), text.splitlines()
        first = next((i for i, (a, b) in enumerate(zip(old, new, strict=False)) if a != b),
                     min(len(old), len(new)))
        pytest.fail(f"protocol/SPEC.md differs from spec.render() from line {first + 1} on "
                    f"(committed: {old[first] if first < len(old) else '<end>'!r}, generated: "
                    f"{new[first] if first < len(new) else '<end>'!r}). It is generated: "
                    f"run `{REGENERATE}` from the repository root.")


def test_render_is_deterministic(text: str) -> None:
    assert spec.render() == text
    assert text.endswith("\n") and not text.endswith("\n\n")


def test_module_prints_the_spec(text: str) -> None:
    out = subprocess.run([sys.executable, "-m", "handarm.protocol.spec"], capture_output=True,
                         text=True, check=True, timeout=60)
    assert out.stdout == text


def test_every_stream_and_concrete_key_is_in_it(text: str) -> None:
    for s in keys.STREAMS:
        assert f"`{s.key}`" in text, s.key
        for c in m.CONTROLLERS if s.per_controller else (None,):
            role = s.roles[-1] if "{role}" in s.key else None
            concrete = keys.key("dep", s, controller=c, role=role)
            concrete = concrete.replace("handarm/dep/", "handarm/<deployment>/")
            assert f"`{concrete}`" in text, concrete


def test_every_schema_and_field_is_in_it(text: str) -> None:
    for schema in m.ALL:
        assert f"### {schema.name} (v {schema.version})" in text, schema.name
        section = text.split(f"### {schema.name} (v {schema.version})", 1)[1]
        section = section.split("\n### ", 1)[0]
        for f in HEADER + schema.fields:
            assert f"| `{f.name}`" in section, (schema.name, f.name)


def test_contract_sections_are_in_it(text: str) -> None:
    for title in ("## Encoding", "## Decoding rules for receivers", "## Controllers",
                  "## Controller state machine", "## Reset handshake", "## Lockstep clock",
                  "## Quality of service", "### Joint limits"):
        assert f"\n{title}\n" in text, title
    for word in ("INIT", "READY", "RUNNING", "SAFE_HOLD", "hold_q", "rejected_stale",
                 "rejected_invalid", "rejected_limits", "rejected_mode", "watchdog", "estop",
                 "HLC", "timestamping", "2-200 ms", "2 encoder counts"):
        assert word in text, word


def test_the_joint_map_matches_the_models() -> None:
    """protocol/messages.py's one joint map: the controllers' slices tile the hand-arm model's
    15 joints in order, the hand's joints are the fingers' in turn, and the puma-finger model
    (the Puma + finger 1) is the map's first nine."""
    from handarm.kinematics import models
    from handarm.kinematics.models.salisbury import FINGER

    ends = [(sl.start, sl.stop) for sl in m.CONTROLLER_SLICES.values()]
    assert ends[0][0] == 0 and ends[-1][1] == models.get("hand-arm").n == m.SYSTEM_JOINTS
    assert all(a[1] == b[0] for a, b in itertools.pairwise(ends))
    hand = m.SYSTEM_JOINT_NAMES[m.CONTROLLER_SLICES["hand_a"].start:]
    assert hand == tuple(f"f{f}_{n}" for f in (1, 2, 3) for n in FINGER.names)
    assert len(m.CONTROLLER_JOINT_NAMES["puma"]) == 6
    assert models.get("puma-finger").n == 6 + len(FINGER.names)
