"""The project's Zenoh router: a Python process (no zenohd can be installed here)."""

from __future__ import annotations

import argparse

from handarm import log
from handarm.protocol import session
from handarm.signals import StopFlag


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("router", help="run a Zenoh router for the processes to meet at")
    p.add_argument("--listen", "-l", metavar="ENDPOINT", action="append", default=None,
                   help="endpoint to listen on (repeatable; default tcp/127.0.0.1:7447)")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING"))
    p.set_defaults(func=cmd_router)


def cmd_router(args: argparse.Namespace) -> int:
    logger = log.setup("router", args.log_level)
    stop = StopFlag().install()
    listen = args.listen or [session.DEFAULT_ROUTER]
    with session.open_session(session.make_config("router", listen=listen)):
        logger.info("listening on %s", ", ".join(listen))
        while not stop.wait(0.2):
            pass
        logger.info("stopping (signal %s)", stop.signal)
    return 0
