"""The `handarm` command. Each package adds its subcommands through its own `cli.register`.

Adding a command: write `<package>/cli.py` with `register(subparsers)` (and, for a benchmark,
`register_bench(bench_subparsers)`), then list the module in COMMAND_MODULES.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from handarm.config import ConfigError
from handarm.protocol.session import SessionError

COMMAND_MODULES = ("handarm.sim.cli", "handarm.sim.bench", "handarm.servo_emulator.cli",
                   "handarm.servo_emulator.bench",
                   "handarm.supervisor.cli", "handarm.deploy.router", "handarm.deploy.recorder",
                   "handarm.deploy.launch", "handarm.deploy.report")


def parser() -> argparse.ArgumentParser:
    root = argparse.ArgumentParser(
        prog="handarm",
        description="The MIT AI Lab hand-arm report (Puma 560 + Salisbury hand) as software.")
    sub = root.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench = sub.add_parser("bench", help="benchmarks (timings are measured, never asserted)")
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="BENCH")
    for name in COMMAND_MODULES:
        module = importlib.import_module(name)
        if hasattr(module, "register"):
            module.register(sub)
        if hasattr(module, "register_bench"):
            module.register_bench(bench_sub)
    return root


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    try:
        return int(args.func(args))
    except (ConfigError, SessionError, ValueError, KeyError, FileNotFoundError,
            RuntimeError) as exc:
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"handarm: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("handarm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
