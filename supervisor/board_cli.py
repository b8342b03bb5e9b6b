"""`handarm board NAME`: one supervisor board as a process."""

from __future__ import annotations

import argparse

from handarm import config
from handarm.config import add_config_options
from handarm.protocol import session
from handarm.runtime import log
from handarm.runtime.signals import StopFlag

from . import force_acq, kinematics_board, servo_comm

BOARDS = {"servo_comm": servo_comm.run, "force_acq": force_acq.run,
          "kinematics": kinematics_board.run}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("board", help="run one supervisor board (servo_comm, force_acq, "
                       "kinematics) on the bus",
                       description="One of the report's three VMEbus boards as a process: "
                       "servo_comm talks to the controllers, force_acq acquires the forces, "
                       "kinematics runs the solver.")
    p.add_argument("name", choices=list(BOARDS), help="which board")
    add_config_options(p)
    session.add_session_arguments(p)
    p.add_argument("--log-level", default="INFO", choices=("DEBUG", "INFO", "WARNING"),
                   help="the least severe log record written")
    p.set_defaults(func=cmd_board)


def cmd_board(args: argparse.Namespace) -> int:
    cfg = config.load(args.config, args.overrides)
    zconfig = session.config_from_args(args, args.name)  # its errors before the logs start
    logger = log.setup(args.name, args.log_level)
    stop = StopFlag().install()
    return BOARDS[args.name](cfg, zconfig, stop, logger)
