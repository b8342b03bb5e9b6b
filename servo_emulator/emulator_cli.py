"""`handarm emulator`: the emulated hardware as a process."""

from __future__ import annotations

import argparse

from handarm import config
from handarm.config import add_config_options
from handarm.protocol import session
from handarm.runtime import log
from handarm.runtime.signals import StopFlag

from . import process


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("emulator", help="run the emulated hardware (3 controllers, sensors, "
                       "world) on the bus",
                       description="The three Unimation controller emulators, the force "
                       "sensors and the world, in one process (contact couples them).")
    add_config_options(p)
    session.add_session_arguments(p)
    p.add_argument("--clock", choices=("real", "lockstep"), default="real",
                   help="real: ticks on the real-time clock; lockstep: one tick per "
                   "clock/tick message, as servo_emulator/lockstep.py sends them")
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING"),
                   help="the least severe log record written")
    p.set_defaults(func=cmd_emulator)


def cmd_emulator(args: argparse.Namespace) -> int:
    cfg = config.load(args.config, args.overrides)
    zconfig = session.config_from_args(args, "emulator")  # its errors before the logs start
    logger = log.setup("emulator", args.log_level)
    stop = StopFlag().install()
    return process.run(cfg, zconfig, args.clock == "lockstep", stop, logger)
