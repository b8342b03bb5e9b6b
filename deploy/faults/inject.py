"""`handarm inject`: one fault into a running system (launched with `--faults`).

    handarm inject kill|stop|cont|restart NAME      a process of the launch (signals, local)
    handarm inject message STREAM ACTION [...]      drop, delay, duplicate, reorder, corrupt
    handarm inject sensor ACTION [--sensor S]       frozen, nan, spike, saturation,
                                                    bias_drift, noise
    handarm inject controller NAME ACTION           freeze, encoder_glitch
    handarm inject clear [ROLE]                     end every fault (of one process)

Which messages or ticks: --probability P (default 1), --count N (0: no limit), --duration S
(0: until cleared); a burst is `--count N`. Magnitudes: --delay-ms, --jitter-ms, --magnitude
(spike N, bias_drift N/s, noise factor, encoder_glitch rad). Which system: as `handarm ctl`
(--run DIR, --connect E, or the newest running launch); process faults need the run's
directory (its processes.json) and this host. Exit status: 0 injected, 1 refused or not
answered, 2 a bad argument.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from handarm.cli import RawDescriptionHelpFormatter
from handarm.deploy.ops.ctl import RUNS, add_target_arguments, find_system
from handarm.deploy.ops.operator import client_config
from handarm.protocol import keys, session
from handarm.protocol import messages as msg
from handarm.protocol.fault_spec import (
    CONTROLLER_ACTIONS,
    MESSAGE_ACTIONS,
    SENSOR_ACTIONS,
    SENSORS,
    FaultSpec,
)

from .injector import SIGNALS, InjectError, Injector, request_restart, signal_process

PROCESSES = ("emulator", "servo_comm", "force_acq", "kinematics", "recorder")
MAGNITUDE_ACTIONS = ("spike", "bias_drift", "noise", "encoder_glitch")  # what --magnitude sets


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("inject", help="inject one fault into a running system",
                       description=__doc__.split("\n\n")[0],
                       formatter_class=RawDescriptionHelpFormatter,
                       epilog=__doc__.split("\n\n", 1)[1])
    add_target_arguments(p, "injector")
    cmd = p.add_subparsers(dest="fault", required=True, metavar="FAULT")
    for action in (*SIGNALS, "restart"):
        a = cmd.add_parser(action, help=f"{action} a process of the launch")
        a.add_argument("name", choices=PROCESSES)
    m = cmd.add_parser("message", help="a message fault at the stream's publisher")
    m.add_argument("stream", help="a key template of the key table, e.g. sys/setpoint, "
                   "ctrl/{controller}/setpoint, sensors/raw")
    m.add_argument("action", choices=MESSAGE_ACTIONS)
    m.add_argument("--controller", default="", choices=("", *msg.CONTROLLERS),
                   help="one controller's key of a per-controller stream")
    s = cmd.add_parser("sensor", help="a force sensor fault")
    s.add_argument("action", choices=SENSOR_ACTIONS)
    s.add_argument("--sensor", default="all", choices=SENSORS, help="which sensor")
    c = cmd.add_parser("controller", help="a controller fault")
    c.add_argument("controller", choices=msg.CONTROLLERS)
    c.add_argument("action", choices=CONTROLLER_ACTIONS)
    for q in (m, s, c):
        q.add_argument("--probability", type=float, default=1.0, metavar="P",
                       help="the chance that each message or tick is affected, in (0, 1]")
        q.add_argument("--count", type=int, default=0, metavar="N",
                       help="messages or ticks affected, then the fault ends (0: no limit)")
        q.add_argument("--duration", type=float, default=0.0, metavar="S",
                       help="seconds, then the fault ends (0: until cleared)")
        q.add_argument("--seed", type=int, default=0,
                       help="the seed of the fault's random draws (probability, jitter)")
    m.add_argument("--delay-ms", type=float, default=0.0, help="delay: how long each message "
                   "is held")
    m.add_argument("--jitter-ms", type=float, default=0.0, help="delay: each message's delay "
                   "varies by up to +- this, at random")
    for q in (s, c):
        q.add_argument("--magnitude", type=float, default=0.0,
                       help="spike: N; bias_drift: N/s; noise: the factor on the sensor "
                       "noise (> 1); encoder_glitch: rad")
    cl = cmd.add_parser("clear", help="end every fault (of one process)")
    cl.add_argument("role", nargs="?", choices=keys.HARDWARE_ROLES)
    p.set_defaults(func=cmd_inject)


def spec_of(args: argparse.Namespace) -> FaultSpec:
    """The FaultSpec of a message, sensor or controller fault (FaultSpecError if wrong; a
    ValueError for an option the action does not take)."""
    if args.fault == "message" and args.action != "delay" and (args.delay_ms or args.jitter_ms):
        raise ValueError(f"--delay-ms/--jitter-ms are the delay action's: drop them, or inject "
                         f"delay rather than {args.action}")
    if args.fault != "message" and args.magnitude and args.action not in MAGNITUDE_ACTIONS:
        raise ValueError(f"--magnitude: {args.action} takes none (it is for "
                         f"{', '.join(MAGNITUDE_ACTIONS)}): drop it")
    common = {"probability": args.probability, "count": args.count,
              "duration_s": args.duration, "seed": args.seed}
    if args.fault == "message":
        return FaultSpec(kind="message", action=args.action, stream=args.stream,
                         controller=args.controller, delay_ms=args.delay_ms,
                         jitter_ms=args.jitter_ms, **common)
    if args.fault == "sensor":
        return FaultSpec(kind="sensor", action=args.action, sensor=args.sensor,
                         magnitude=args.magnitude, **common)
    return FaultSpec(kind="controller", action=args.action, controller=args.controller,
                     magnitude=args.magnitude, **common)


def cmd_inject(args: argparse.Namespace) -> int:
    if not args.timeout > 0:
        raise ValueError(f"--timeout must be > 0, got {args.timeout}")
    if args.fault in (*SIGNALS, "restart"):
        return _process_fault(args)
    spec = None if args.fault == "clear" else spec_of(args)  # FaultSpecError: exit 2
    target = find_system(args.run, args.connect, args.deployment)
    keys.prefix(target.deployment)
    zconf = client_config(target.endpoint, args.users or target.users,
                          args.tls_ca or target.tls_ca, role="injector")
    with session.open_session(zconf) as zs:
        injector = Injector(zs, target.deployment, sender=f"injector/cli-{os.getpid()}")
        try:
            if spec is None:
                roles = (args.role,) if args.role else keys.HARDWARE_ROLES
                injector.clear(roles, args.timeout)
                detail = f"cleared every fault of {', '.join(roles)}"
            else:
                detail = injector.inject(spec, timeout=args.timeout)
        except (InjectError, TimeoutError) as e:
            print(f"handarm inject: {e}")
            return 1
        finally:
            injector.close()
    print(detail)
    return 0


def _process_fault(args: argparse.Namespace) -> int:
    run = args.run or _newest_run()
    try:
        if args.fault == "restart":
            pid = request_restart(run, args.name, max(args.timeout, 60.0))
            print(f"{args.name} restarted: pid {pid} (the system awaits a reset: "
                  "`handarm ctl reset`)")
        else:
            pid = signal_process(run, args.name, args.fault)
            print(f"{args.fault} {args.name} (pid {pid})")
    except InjectError as e:
        print(f"handarm inject: {e}")
        return 1
    return 0


def _newest_run() -> Path:
    runs = sorted(RUNS.glob("*/processes.json"), key=lambda p: p.stat().st_mtime)
    if not runs:
        raise FileNotFoundError("no launch under runs/: give --run DIR")
    return runs[-1].parent
