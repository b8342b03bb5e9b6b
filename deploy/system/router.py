"""The project's Zenoh router: a Python process (no zenohd can be installed here)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from handarm import config
from handarm.config import add_config_options
from handarm.protocol import acl, credentials, rate_limits, session
from handarm.runtime import log, realtime
from handarm.runtime.signals import StopFlag


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("router", help="run a Zenoh router for the processes to meet at")
    p.add_argument("--listen", "-l", metavar="ENDPOINT", action="append", default=None,
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    p.add_argument("--users", type=Path, metavar="FILE",
                   help="secure the bus: usrpwd authentication with this credentials file "
                   "(protocol/credentials.py) and the key table's access control, default deny")
    p.add_argument("--deployment",
                   help="the deployment whose access control applies (with --users; default: "
                   "default)")
    p.add_argument("--tls-cert", type=Path, metavar="FILE",
                   help="TLS listeners (tls/HOST:PORT): the router's certificate (PEM)")
    p.add_argument("--tls-key", type=Path, metavar="FILE",
                   help="TLS listeners: the router's private key (PEM)")
    p.add_argument("--mesh", action="store_true",
                   help="the peers that connect here link to each other directly "
                   "(deploy/README.md): never forward between them")
    p.add_argument("--realtime", type=int, default=0, metavar="PRIORITY",
                   help="SCHED_FIFO priority of every thread once listening (handarm/"
                   "runtime/realtime.py; 0: normal scheduling; default: %(default)d)")
    p.add_argument("--realtime-required", action="store_true",
                   help="a refused --realtime is an error (default: a warning)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING"),
                   help="the least severe log record written")
    add_config_options(p)  # the system's rates: each network writer's ceilings
    p.set_defaults(func=cmd_router)


def secure(users: Path, deployment: str) -> dict[str, Any]:
    """The router's configuration entries of a secured bus."""
    credentials.read(users)  # CredentialsError: mode, format, roles
    return {"transport/auth/usrpwd/dictionary_file": str(users.resolve()),
            "access_control": acl.access_control(deployment)}


def rates(cfg: config.Config) -> rate_limits.Rates:
    """The system's own rates, which bound what a network writer may send."""
    return rate_limits.Rates(
        loop_hz=max(cfg.supervisor.kinematics.rate_hz, 1.0 / cfg.emulator.setpoint_period_s),
        heartbeat_hz=cfg.bus.heartbeat_hz)


def listen_endpoints(args: argparse.Namespace) -> list[str]:
    """The endpoints to listen on, the options checked first: ValueError for those that cannot
    take effect together."""
    if args.deployment is not None and args.users is None:
        raise ValueError("--deployment names the access control of a secured bus: add "
                         "--users FILE, or drop --deployment")
    listen = args.listen or [session.DEFAULT_ROUTER]
    tls = [e for e in listen if e.startswith("tls/")]
    if tls and (args.tls_cert is None or args.tls_key is None):
        raise ValueError(f"--listen {tls[0]}: a TLS listener needs --tls-cert FILE and "
                         "--tls-key FILE")
    if not tls and (args.tls_cert is not None or args.tls_key is not None):
        raise ValueError("--tls-cert/--tls-key serve TLS listeners: add --listen "
                         "tls/HOST:PORT")
    return listen


def cmd_router(args: argparse.Namespace) -> int:
    listen = listen_endpoints(args)
    deployment = args.deployment or "default"
    bound = rates(config.load(args.config, args.overrides))
    extra = {**({} if args.users is None else secure(args.users, deployment)),
             **session.tls_options(certificate=args.tls_cert, private_key=args.tls_key),
             "downsampling": rate_limits.downsampling(bound)}
    realtime.check_priority(args.realtime)
    logger = log.setup("router", args.log_level)
    stop = StopFlag().install()
    if args.mesh:  # a peer's messages reach the others on their own links, not twice
        extra["routing/router/peers_failover_brokering"] = False
    with session.open_session(session.make_config("router", listen=listen, extra=extra)):
        logger.info("listening on %s%s%s%s", ", ".join(listen),
                    "; a mesh: never forwarding between its peers" if args.mesh else "",
                    "" if args.users is None else
                    f"; secured: users of {args.users}, access control of deployment "
                    f"{deployment}, default deny", "" if args.tls_cert is None else
                    f"; TLS certificate {args.tls_cert}")
        logger.info("network writers bounded: each loop input at %g x its rate (%g Hz at the "
                    "loop's rate) per session", rate_limits.CEILING,
                    rate_limits.CEILING * bound.loop_hz)
        realtime.promote(args.realtime, logger, args.realtime_required)
        while not stop.wait(0.2):
            pass
        logger.info("stopping (signal %s)", stop.signal)
    return 0
