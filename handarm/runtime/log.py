"""One log format for every process: time, level, role, message, on stderr."""

from __future__ import annotations

import logging
import sys

FORMAT = "%(asctime)s.%(msecs)03d %(levelname)-7s %(name)s: %(message)s"


def setup(role: str, level: str = "INFO") -> logging.Logger:
    """Configure the root logger once for a process and return the role's logger."""
    logging.basicConfig(stream=sys.stderr, level=level.upper(), format=FORMAT,
                        datefmt="%Y-%m-%dT%H:%M:%S")
    return logging.getLogger(f"handarm.{role}")
