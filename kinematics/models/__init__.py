"""Robot models as data. `models.get(name)` returns the (cached, immutable) model.

    from handarm.kinematics import models
    m = models.get("hand-arm")
    x, J = m.task(m.q0), m.task_jacobian(m.q0)
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache

from . import hand, planar4, puma560
from .base import Model, ModelData, TaskKind, TaskLayout

_BUILDERS: dict[str, Callable[[], Model]] = {
    "planar4": planar4.build,
    "puma560": puma560.build,
    "salisbury-finger": hand.build_finger,
    "salisbury-hand": hand.build_hand,
    "puma-finger": hand.build_puma_finger,
    "hand-arm": hand.build_hand_arm,
}


def names() -> tuple[str, ...]:
    return tuple(_BUILDERS)


@cache
def get(name: str) -> Model:
    try:
        builder = _BUILDERS[name]
    except KeyError:
        raise KeyError(f"unknown model {name!r}; known: {', '.join(_BUILDERS)}") from None
    return builder()


__all__ = ["Model", "ModelData", "TaskKind", "TaskLayout", "get", "names"]
