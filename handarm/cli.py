"""The `handarm` command. Each package adds its subcommands through its own `register`.

Adding a command: write `register(subparsers)` in its module (for a benchmark,
`register_bench(bench_subparsers)`) and list it in COMMANDS (BENCHES) with a one-line help.
Only the module of the command being run is imported (not numba, matplotlib, ... for every
command): a command starts sooner, and a process started beside a running control loop costs
it less.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from typing import Any

# command -> (module, one-line help for `handarm --help`)
COMMANDS = {
    "demo": ("handarm.deploy.system.demo",
             "the main job: every simulation, then the whole system on the bus"),
    "sim": ("handarm.sim.sim_cli", "one of the report's simulations, in process"),
    "launch": ("handarm.deploy.system.launch",
               "the whole system as processes, through one scenario"),
    "ctl": ("handarm.deploy.ops.ctl",
            "steer a running system: status, estop, reset, task, behaviour, tare"),
    "inject": ("handarm.deploy.faults.inject",
               "inject one fault into a running system (launched with --faults)"),
    "faults": ("handarm.deploy.faults.suite",
               "the fault-injection scenarios against a launched system, with numbers"),
    "report": ("handarm.deploy.record.report",
               "a launched run's summary and plots, from its recording"),
    "emulator": ("handarm.servo_emulator.emulator_cli",
                 "the emulated hardware: 3 controllers, sensors, the world"),
    "board": ("handarm.supervisor.board_cli",
              "one supervisor board: servo_comm, force_acq, kinematics"),
    "router": ("handarm.deploy.system.router", "a Zenoh router for the processes to meet at"),
    "record": ("handarm.deploy.record.recorder",
               "every message of a deployment into an MCAP file"),
    "relay": ("handarm.deploy.bench.relay", "a pure relay of the latency baseline"),
    "replica": ("handarm.deploy.bench.replica",
                "one process's bus traffic without its work (bench cpu's floor)"),
    "stalls": ("handarm.deploy.faults.stalls",
               "how long each CPU goes without running (host vs guest stalls)"),
}
BENCHES = {
    "solver": ("handarm.deploy.bench.solver_step", "one full solver step, per model"),
    "emulator": ("handarm.deploy.bench.emulator", "the emulated hardware in real time"),
    "tick": ("handarm.deploy.bench.tick",
             "the emulator's CPU per servo tick in process (tick and writes)"),
    "servo": ("handarm.deploy.bench.servo",
              "the servo law per joint: step, hold after a move, ramp tracking"),
    "latency": ("handarm.deploy.bench.latency",
                "the control loop's latency against a pure relay"),
    "cpu": ("handarm.deploy.bench.cpu",
            "each process's CPU and context switches against its bus traffic alone"),
    "imports": ("handarm.deploy.bench.imports",
                "each process's start-up time and whether it loads matplotlib or numba"),
    "observer": ("handarm.deploy.bench.observer",
                 "a BLOCK stream's latency while the recorder is stopped"),
}


class HelpFormatter(argparse.HelpFormatter):
    """Names each option's default in its help: " (default: X)" is added unless the help
    already spells it with %(default)s, or the default says nothing (None, False, empty)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help
        default = action.default
        if (text is None or "%(default" in text or default is None or default is False
                or default is argparse.SUPPRESS or default in ("", [], ())
                or not (action.option_strings or action.nargs in ("?", "*"))):
            return text
        return f"{text} (default: %(default)s)"


class RawDescriptionHelpFormatter(argparse.RawDescriptionHelpFormatter, HelpFormatter):
    """HelpFormatter for a command whose description and epilog are laid out by hand."""


class Parser(argparse.ArgumentParser):
    """The parser of every command and subcommand (add_subparsers makes parsers of the class
    of their parent): HelpFormatter unless a command asks for another."""

    def __init__(self, *args: Any, formatter_class: type[argparse.HelpFormatter] = HelpFormatter,
                 **kwargs: Any) -> None:
        super().__init__(*args, formatter_class=formatter_class, **kwargs)


def parser(argv: Sequence[str] = ()) -> argparse.ArgumentParser:
    """The parser for `argv`: the full one of the command it names, a stub for the others."""
    root = Parser(
        prog="handarm",
        description="The MIT AI Lab hand-arm report (Puma 560 + Salisbury hand) as software.")
    sub = root.add_subparsers(dest="command", required=True, metavar="COMMAND")
    wanted = argv[0] if argv else None
    for name, (module, text) in COMMANDS.items():
        if name == wanted:
            importlib.import_module(module).register(sub)
        else:
            sub.add_parser(name, help=text)
    bench = sub.add_parser("bench", help="benchmarks (timings are measured, never asserted)")
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="BENCH")
    wanted_bench = argv[1] if wanted == "bench" and len(argv) > 1 else None
    for name, (module, text) in BENCHES.items():
        if name == wanted_bench:
            importlib.import_module(module).register_bench(bench_sub)
        else:
            bench_sub.add_parser(name, help=text)
    return root


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parser(argv).parse_args(argv)
    try:
        return int(args.func(args))
    except (ValueError, KeyError, FileNotFoundError, RuntimeError) as exc:
        # ConfigError, TaskError (ValueError), SessionError (RuntimeError) included
        message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"handarm: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("handarm: interrupted", file=sys.stderr)
        return 130


def entry() -> int:
    """The `handarm` command (and `python -m handarm.cli`): a process of its own, whose zenoh
    threads are set up before any session opens (protocol/session.py: use_lean_runtime)."""
    from handarm.protocol import session  # every command but --help imports numpy anyway

    session.use_lean_runtime()
    return main()


if __name__ == "__main__":
    sys.exit(entry())
