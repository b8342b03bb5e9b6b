"""What a flood costs is bounded at the router: a rate ceiling per key for every writer that is
not this host's loop (zenoh's ingress downsampling on every link but the loop's unix sockets).

A loop process of the router's host links over `session.LOOP_PROTOCOL`: nothing of its traffic
is limited. Every other session (a tool, any login allowed to publish, a loop process on
another host) is limited on each periodic key the loop reads (states, set-points, sensor
blocks, forces, heartbeats) to `CEILING` times the key's own rate, so that a flood reaches the
loop at no more than that whatever its sender sends: the router drops the excess before any
loop process receives it. zenoh's downsampler keeps one message per 1/ceiling s and drops the
rest, bursts included, so the keys sent on events and in bursts (commands, replies, fault
reports, statuses, `clock/tick`) are not limited here: a reset and the task right after it
must both arrive. Their receivers bound what a flood costs them (rings, the sequence rule).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from . import keys
from . import messages as msg
from .session import LOOP_PROTOCOL, PROTOCOLS

CEILING = 2.0  # times a key's own rate


@dataclass(frozen=True)
class Rates:
    """The system's own rates, from its configuration (the launch gives the router the same
    configuration as every process)."""

    loop_hz: float  # the fastest of the kinematics rate and the controllers' set-point rate
    heartbeat_hz: float


# Each key a loop process reads, by the rate its writers send it at
LOOP_RATE = (keys.CTRL_STATE, keys.CTRL_SETPOINT, keys.SENSORS_RAW, keys.SYS_STATE,
             keys.SYS_FORCES, keys.SYS_SETPOINT)
HEARTBEAT_RATE = (keys.PROC_HEARTBEAT,)
UNLIMITED = (keys.CTRL_STATUS, keys.SYS_STATUS, keys.PROC_INPUTS, keys.CTRL_COMMAND,
             keys.OPS_COMMAND, keys.OPS_REPLY, keys.SYS_FAULT, keys.FAULT, keys.FAULT_REPLY,
             keys.CLOCK_TICK)


def loop_inputs() -> tuple[keys.Stream, ...]:
    """Every stream a loop process (keys.HARDWARE_ROLES) subscribes to, tokens aside."""
    return tuple(s for s in keys.STREAMS if s.schema is not None and
                 set(s.subscribers) & set(keys.HARDWARE_ROLES))


def ceiling_hz(stream: keys.Stream, rates: Rates) -> float | None:
    """The most messages per second one network session may put on one key of `stream`
    (None: not limited)."""
    if stream in UNLIMITED:
        return None
    for group, hz in ((LOOP_RATE, rates.loop_hz), (HEARTBEAT_RATE, rates.heartbeat_hz)):
        if stream in group:
            return CEILING * hz
    raise KeyError(f"{stream.key}: a loop input without a rate ceiling (protocol/"
                   "rate_limits.py)")


def concrete_keys(stream: keys.Stream) -> list[str]:
    """The stream's keys below handarm/<deployment>/, every controller and role spelled out:
    zenoh's downsampler shares one budget among the keys a rule matches."""
    out = [stream.key]
    if stream.per_controller:
        out = [k.replace("{controller}", c) for k in out for c in msg.CONTROLLERS]
    if "{role}" in stream.key:
        out = [k.replace("{role}", r) for k in out for r in stream.roles]
    return out


def downsampling(rates: Rates) -> list[dict[str, Any]]:
    """The router's `downsampling` configuration: on ingress over every link protocol but the
    loop's, each loop input's keys (of any deployment) at their ceiling."""
    rules = [{"key_expr": f"handarm/*/{k}", "freq": hz}
             for s in loop_inputs() if (hz := ceiling_hz(s, rates)) is not None
             for k in concrete_keys(s)]
    return [{"id": "network-writers-bounded",
             "link_protocols": [p for p in PROTOCOLS if p != LOOP_PROTOCOL],
             "flows": ["ingress"], "messages": ["put"], "rules": rules}]
