"""`handarm ctl`: steer a running system (for people and for tests).

    handarm ctl status                 the system mode, controllers, processes, the task
    handarm ctl estop [REASON]         safe hold now (waits until every controller holds)
    handarm ctl reset                  leave safe hold (waits until the system is READY)
    handarm ctl task FILE              a new task (TOML, supervisor/task.py) from here on
    handarm ctl behaviour NAME         finger-first, arm-only, finger-only, basic
    handarm ctl tare                   measure the force sensors' bias (hold the hand still)

Which system: `--connect ENDPOINT` (the router), or `--run DIR` (a launch's output directory:
its launch.json names the router), or by default the newest `runs/*/launch.json` whose launch
is still running. Every command is checked here first (a task file, a behaviour name), then
sent on ops/command; the board that handles it answers (ops/reply/<role>) and `ctl` prints
that answer. Exit status: 0 done, 1 refused or not seen in time, 2 a bad argument.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from handarm.kinematics import gains
from handarm.protocol import keys, session
from handarm.supervisor.task import parse

from .operator import Operator, client_config

RUNS = Path("runs")
INPUTS_WAIT_S = 1.2  # status: each process's InputStatus comes once a second
SETTLE_S = 10.0  # reset: servo_comm retries until every controller is at standstill (5 s)


class CtlError(RuntimeError):
    """The command was refused, or its effect was not seen in time."""


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ctl", help="steer a running system: status, estop, reset, task, "
                       "behaviour, tare", description=__doc__.split("\n\n")[0])
    add_target_arguments(p, "operator")
    p.add_argument("--json", action="store_true", help="print the outcome as JSON")
    cmd = p.add_subparsers(dest="ctl", required=True, metavar="COMMAND")
    cmd.add_parser("status", help="system mode, controllers, processes, task")
    e = cmd.add_parser("estop", help="safe hold now")
    e.add_argument("reason", nargs="?", default="operator",
                   help="why, sent with the command")
    cmd.add_parser("reset", help="leave safe hold, once its cause is gone")
    t = cmd.add_parser("task", help="a new task (TOML file)")
    t.add_argument("file", type=Path)
    b = cmd.add_parser("behaviour", help="the gain policy (alpha gains)")
    b.add_argument("name", help=", ".join(gains.BEHAVIOURS))
    cmd.add_parser("tare", help="measure the force sensors' bias")
    p.set_defaults(func=cmd_ctl)


def add_target_arguments(p: argparse.ArgumentParser, role: str) -> None:
    """Which system, and how to get in: --connect | --run, --deployment, --users, --tls-ca,
    --timeout (`handarm ctl`, `handarm inject`)."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--connect", metavar="ENDPOINT", help="the system's router")
    where.add_argument("--run", type=Path, metavar="DIR",
                       help="a launch's output directory (default: the newest running one "
                       "under runs/)")
    p.add_argument("--deployment", help="the deployment name (default: the run's)")
    p.add_argument("--users", type=Path, metavar="FILE",
                   help=f"a secured bus's credentials file (default: the run's); logs in as "
                   f"the {role} role")
    p.add_argument("--tls-ca", type=Path, metavar="FILE",
                   help="TLS links: the CA certificate to trust (default: the run's)")
    p.add_argument("--timeout", type=float, default=5.0, metavar="S",
                   help="how long to wait for an answer (default: %(default)g s)")


@dataclass(frozen=True)
class Target:
    """The system to steer: its router, deployment, and how to get in."""

    endpoint: str
    deployment: str
    users: Path | None = None  # a secured bus's credentials file
    tls_ca: Path | None = None  # TLS links: the CA to trust


def find_system(run: Path | None, connect: str | None, deployment: str | None) -> Target:
    """The system of `--connect`, of `--run DIR`, or the newest running launch."""
    if connect is not None:
        return Target(connect, deployment or "default")
    if run is not None:
        info = _launch_info(run / "launch.json")
        if info is None:
            raise FileNotFoundError(f"{run / 'launch.json'}: no launch there (or it has not "
                                    "started its router yet)")
    else:
        infos = [(p.stat().st_mtime, i) for p in RUNS.glob("*/launch.json")
                 if (i := _launch_info(p)) is not None and _alive(i.get("pid", 0))]
        if not infos:
            raise FileNotFoundError("no running system found under runs/ (start one with "
                                    "`handarm launch --scenario hold`), or give --run DIR or "
                                    "--connect ENDPOINT")
        info = max(infos, key=lambda t: t[0])[1]
    users, tls_ca = info.get("users"), info.get("tls_ca")
    return Target(str(info["endpoint"]), deployment or str(info["deployment"]),
                  None if users is None else Path(users), None if tls_ca is None else
                  Path(tls_ca))


def _launch_info(path: Path) -> dict[str, Any] | None:
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    return info if isinstance(info, dict) and "endpoint" in info else None


def _alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def cmd_ctl(args: argparse.Namespace) -> int:
    if not args.timeout > 0:
        raise ValueError(f"--timeout must be > 0, got {args.timeout}")
    argument = _checked_argument(args)
    target = find_system(args.run, args.connect, args.deployment)
    keys.prefix(target.deployment)  # ValueError for a bad name
    zconf = client_config(target.endpoint, args.users or target.users,
                            args.tls_ca or target.tls_ca)
    with session.open_session(zconf) as zs:
        op = Operator(zs, target.deployment, sender=f"operator/ctl-{os.getpid()}")
        try:
            outcome = run_command(op, args.ctl, argument, args.timeout)
        except (CtlError, TimeoutError) as e:
            outcome = {"ok": False, "error": str(e)}
        finally:
            op.close()
    if args.json:
        print(json.dumps(outcome, indent=2))
    elif outcome["ok"]:
        print(outcome["text"])
    else:
        print(f"handarm ctl {args.ctl}: {outcome['error']}")
    return 0 if outcome["ok"] else 1


def _checked_argument(args: argparse.Namespace) -> str:
    """The command's argument, checked before anything is sent (ValueError: exit 2)."""
    if args.ctl == "task":
        return _task_text(args.file)
    if args.ctl == "behaviour":
        gains.policy(args.name)
        return str(args.name)
    if args.ctl == "estop":
        return str(args.reason)
    return ""


def _task_text(path: Path) -> str:
    text = path.read_text(encoding="utf-8")  # FileNotFoundError: exit 2
    parse(text)  # TaskError (a ValueError) names the key
    return text


def run_command(op: Operator, command: str, argument: str, timeout: float) -> dict[str, Any]:
    """Carry out one ctl command with `op`; {"ok": True, "text": ..., ...} or CtlError."""
    if command == "status":
        return _status(op, timeout)
    reply = op.request(command, argument, timeout)
    if not reply["accepted"]:
        raise CtlError(f"refused: {reply['detail']}")
    out: dict[str, Any] = {"ok": True, "command": command, "detail": reply["detail"]}
    op.wait(lambda o: o.status is not None, timeout, "a system status from servo_comm")
    if command == "estop":
        op.wait(lambda o: o.mode() == "SAFE_HOLD" and len(o.controllers) == 3 and all(
            c["mode"] == "SAFE_HOLD" for c in o.controllers.values()), timeout,
            "every controller in SAFE_HOLD")
    elif command == "reset":
        op.wait(lambda o: o.mode() in ("READY", "RUNNING"), SETTLE_S, "the system READY")
    out["mode"] = op.mode()
    out["text"] = f"{command}: {reply['detail']} (system {out['mode'] or 'silent'})"
    return out


def _status(op: Operator, timeout: float) -> dict[str, Any]:
    op.wait(lambda o: o.status is not None, timeout, "a system status from servo_comm")
    time.sleep(0.3)  # controllers' statuses (10 Hz) and the newest diagnostics
    with contextlib.suppress(TimeoutError):  # the processes' input counts (1 Hz)
        op.wait(lambda o: set(keys.HARDWARE_ROLES) & o.alive <= set(o.inputs),
                INPUTS_WAIT_S, "every process's input status")
    with op.lock:
        s, d = dict(op.status or {}), dict(op.diag or {})
        controllers = {c: {"mode": m["mode"], "fault": m["fault"]}
                       for c, m in sorted(op.controllers.items())}
        alive = sorted(op.alive)
    inputs = op.refused()
    out: dict[str, Any] = {
        "ok": True, "mode": s["mode"], "fault": s["fault"], "controllers": controllers,
        "alive": alive, "forwarded": s["forwarded"], "rejected": s["rejected"],
        "inputs": inputs}
    lines = [f"system      {s['mode']}" + (f": {s['fault']}" if s["fault"] else ""),
             "controllers " + ", ".join(
                 f"{c} {v['mode']}" + (f" ({v['fault']})" if v["fault"] != "none" else "")
                 for c, v in controllers.items()),
             f"processes   {', '.join(alive) or 'none'}",
             f"set-points  {s['forwarded']} forwarded, {s['rejected']} refused",
             "refused     " + ("; ".join(
                 f"{role} " + ", ".join(f"{n} {r}" for r, n in v["refused"].items())
                 for role, v in inputs.items() if v["refused"]) or "nothing on any input")]
    if d:
        out["task"] = {"name": d["task"], "behaviour": d["behaviour"], "t_s": d["task_t"],
                       "done": d["done"], "e_norm_m": d["e_norm"],
                       "alpha": [float(a) for a in d["alpha"]], "latched": d["latched"],
                       "late_cycles": d["late"], "cycles": d["cycles"]}
        lines.append(f"task        {d['task']} ({d['behaviour']}) at {d['task_t']:.2f} s"
                     f"{' (done)' if d['done'] else ''}, |e| {d['e_norm'] * 1e3:.3f} mm, "
                     f"alpha {', '.join(f'{a:.2f}' for a in d['alpha'])}"
                     f"{', latched' if d['latched'] else ''}")
        lines.append(f"loop        {d['late']} late of {d['cycles']} cycles")
    else:
        lines.append("task        no diagnostics (the kinematics board publishes them "
                     "while the system runs a task)")
    out["text"] = "\n".join(lines)
    return out
