"""`handarm launch`: the whole system as processes, one scenario, a clean stop, a summary.

Start order: the router (a Python process of the project), the recorder (nothing is lost:
it records before anything else speaks), then the emulator and the three boards at once.
The launch waits until every process holds its liveliness token and the system is READY
(the controllers hold; the kinematics board waits for a task), or fails naming what did not
come up. It
then tares (force scenarios), sends the task, and watches: a process that dies ends the run
(non-zero exit naming it), as does a safe hold. Stop order: kinematics, force_acq,
servo_comm (its last words put every controller in safe hold), emulator, recorder, router;
each gets SIGTERM, then SIGABRT (stacks into its log), then SIGKILL.

Every process gets the same configuration (`--config FILE` and the `--set` options, the
scenario's included) and its log in OUT/logs/. One machine by default; see deploy/README.md
for several hosts.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import signal
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from handarm import config
from handarm.config import add_config_options
from handarm.console import ProgressLine
from handarm.deploy.faults.injector import REQUESTS
from handarm.deploy.ops.operator import Operator, client_config
from handarm.deploy.record import report
from handarm.protocol import credentials, session
from handarm.runtime.net import free_port, wait_listening, wait_socket
from handarm.runtime.signals import StopFlag
from handarm.servo_emulator import process as emulator
from handarm.supervisor import force_acq, kinematics_board
from handarm.supervisor.rate import decimation
from handarm.supervisor.task import to_toml

from . import launch_scenarios
from .netns import Host
from .processes import Process, Usage

BOARDS = ("servo_comm", "force_acq", "kinematics")
HARDWARE = ("emulator", *BOARDS)
STOP_ORDER = ("kinematics", "force_acq", "servo_comm", "emulator", "recorder", "router")
# Scheduling: on 2 cores the kernel lets a busy thread finish its slice (~1 ms) before a woken
# one runs, so each hop of the loop would wait behind the recorder. Every process runs above
# normal where allowed; the recorder's reception runs below the real-time loops and its writer
# at this nice, or at recorder.WRITER_NICE beside loops at normal scheduling (recorder.py).
NICE = {"recorder": -10, "emulator": -10, "servo_comm": -10, "kinematics": -10,
        "force_acq": -10, "router": -10}
# SIGTERM to SIGABRT: the recorder first writes what it still holds (a backlog on a busy machine)
STOP_TIMEOUT_S = {"recorder": 60.0}
MAX_SOCKET_PATH = 107  # sun_path: 108 bytes with the final NUL
ROUTER_SOCKET = "router.sock"  # the router's loop socket, in the bus's socket directory
START_TIMEOUT_S = 90.0  # imports and numba's cache: 2-5 s each, much more on a busy machine
RUNNING_TIMEOUT_S = 30.0


class LaunchError(RuntimeError):
    """The system did not come up, or a process died: the message names it."""


@dataclass(frozen=True)
class TlsFiles:
    certificate: Path  # the router's (PEM), naming localhost
    private_key: Path
    ca: Path  # what every other process trusts


@dataclass
class System:
    """The launched processes and an operator session on their router."""

    config_args: list[str]
    out: Path
    record: bool = True
    users: Path | None = None  # a secured bus: its credentials file (protocol/credentials.py)
    tls: TlsFiles | None = None  # TLS links: the router's certificate and key, the CA
    mesh: bool = False  # bus.mesh: the processes on this host link directly (peers)
    # the router's scheduling (the other processes read theirs from the configuration)
    realtime: config.Realtime = field(default_factory=config.Realtime)
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("handarm.launch"))
    processes: dict[str, Process] = field(default_factory=dict)
    exit_codes: dict[str, int] = field(default_factory=dict)
    endpoint: str = ""
    dead: str | None = None
    safe_holds: list[str] = field(default_factory=list)  # faults seen while running
    tolerate_deaths: bool = False  # fault injection: a dead process is noted, not an error
    deaths: list[str] = field(default_factory=list)
    args: dict[str, list[str]] = field(default_factory=dict)  # each process's command line
    hosts: dict[str, Host] = field(default_factory=dict)  # a process on another host (netns)
    # each process's use from `mark_cpu` (once running) to the stop: its Usage at the mark,
    # then % of a core and context switches per second (a process restarted is left out)
    cpu_mark: dict[str, Usage] | None = None
    cpu_percent: dict[str, float] = field(default_factory=dict)
    switches_per_s: dict[str, dict[str, float]] = field(default_factory=dict)
    window_ns: tuple[int, int] = (0, 0)  # time.time_ns() at the mark and at the stop
    # time.monotonic_ns() at the mark and at the stop: the control cycles the latency counts
    # (a cycle's origin_ns is its controller state's sampling time on that clock)
    cycles_ns: tuple[int, int] = (0, 0)
    # the router's loop socket and the peers' (a 0700 directory) while running
    socket_dir: Path | None = None
    loop_endpoint: str = ""  # where this host's loop processes connect: the router's socket
    starts: dict[str, int] = field(default_factory=dict)  # how often each peer started
    sockets: dict[str, Path] = field(default_factory=dict)  # each peer's current socket

    @property
    def mesh_dir(self) -> Path | None:
        """The mesh peers' socket directory (bus.mesh), None without the mesh."""
        return self.socket_dir if self.mesh else None

    @property
    def recording(self) -> Path:
        return self.out / "recording.mcap"

    def _start(self, name: str, args: Sequence[str], append: bool = False) -> None:
        logs = self.out / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        self.args[name] = list(args)
        host = self.hosts.get(name)
        peer, socket = self._peer(name)
        self.processes[name] = Process([*args, *peer], logs / f"{name}.log", name=name,
                                       nice=NICE.get(name, 0), append=append,
                                       prefix=() if host is None else host.prefix)
        if socket is not None:  # the next peer links to it
            try:
                wait_socket(socket, START_TIMEOUT_S, self.check)
            except TimeoutError as e:
                raise LaunchError(f"{name}: {e} (see {self.processes[name].log_path})"
                                  ) from None

    def _write_pids(self) -> None:
        # `handarm inject` reads it
        write_json(self.out / "processes.json",
                   {name: p.pid for name, p in self.processes.items()})

    def restart(self, name: str) -> int:
        """Kill `name` if it still runs and start it again, its log continued; the new pid."""
        if name not in self.processes or name == "router":
            raise LaunchError(f"cannot restart {name!r} (processes: "
                              f"{', '.join(n for n in self.processes if n != 'router')})")
        old = self.processes[name]
        old.signal(signal.SIGKILL)
        old.stop(5.0)
        self.exit_codes.pop(name, None)
        if self.dead == name:
            self.dead = None
        self._start(name, self.args[name], append=True)
        self._write_pids()
        self.log.warning("restarted %s: pid %d", name, self.processes[name].pid)
        return self.processes[name].pid

    def serve_requests(self) -> None:
        """Restart requests of `handarm inject restart` (files in OUT/requests/)."""
        requests = self.out / REQUESTS
        for request in sorted(requests.glob("restart-*")) if requests.is_dir() else []:
            request.unlink()
            name = request.name.removeprefix("restart-")
            try:
                self.restart(name)
            except LaunchError as e:
                self.log.error("%s", e)

    def start(self, deployment: str, roles: Sequence[str] = HARDWARE) -> None:
        """Router, recorder, then the hardware and the boards of `roles` (all by default);
        returns once each is started."""
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}" if self.tls is None else \
            f"tls/localhost:{port}"  # the name a certificate for this host carries
        secured = [] if self.users is None else ["--users", str(self.users)]
        router = [] if self.tls is None else ["--tls-cert", str(self.tls.certificate),
                                              "--tls-key", str(self.tls.private_key)]
        trust = [] if self.tls is None else ["--tls-ca", str(self.tls.ca)]
        connect = ["--connect", self.endpoint, *secured, *trust]
        # a process on another host reaches the router at the host's veth address
        remote = {name: f"tcp/{h.router_ip}:{port}" for name, h in self.hosts.items()}
        self.socket_dir = socket_directory()
        self.loop_endpoint = f"{session.LOOP_PROTOCOL}/{self.socket_dir / ROUTER_SOCKET}"
        listen = [a for e in (self.endpoint, self.loop_endpoint, *remote.values())
                  for a in ("--listen", e)]
        self._start("router", ["router", *listen, *secured, *router,
                               *(["--deployment", deployment] if secured else []),
                               *(["--mesh"] if self.mesh else []),
                               "--realtime", str(self.realtime.priority),
                               *(["--realtime-required"] if self.realtime.required else []),
                               *self.config_args])
        wait_listening(port, START_TIMEOUT_S)
        self.check()
        if self.record:
            self._start("recorder", ["record", "--out", str(self.recording), *connect,
                                     *self.config_args])
        for name in roles:  # the loop: over the router's unix socket, or from another host
            args = ["emulator"] if name == "emulator" else ["board", name]
            here = ["--connect", remote.get(name, self.loop_endpoint), *secured, *trust]
            self._start(name, [*args, *here, *self.config_args])
        self._write_pids()

    def _peer(self, name: str) -> tuple[list[str], Path | None]:
        """A mesh member's session options and socket: a peer listening on a unix socket of
        its own, new at each start, that links to every member running (their sockets exist:
        each start waits for its socket). The launch makes the links, one per pair, not
        zenoh's gossip: with gossip a peer restarted at once can be left without some links,
        and with every peer dialling every other one can start without any (docs/decisions.md,
        "The mesh"). A process on another host, and the router, are not members."""
        if self.mesh_dir is None or name == "router" or name in self.hosts:
            return [], None
        self.starts[name] = n = self.starts.get(name, 0) + 1
        socket = session.peer_socket(self.mesh_dir, name, n)
        links = [self.sockets[other] for other, p in self.processes.items()
                 if other in self.sockets and other != name and p.alive()]
        self.sockets[name] = socket
        return session.peer_arguments(socket, links), socket

    def session_config(self) -> Any:
        """The launch's own (operator) session on the router."""
        return client_config(self.endpoint, self.users,
                               None if self.tls is None else self.tls.ca)

    def check(self) -> None:
        """LaunchError naming the first process that is no longer running (with
        `tolerate_deaths`, each death is noted once and the run goes on)."""
        for name, p in self.processes.items():
            if not p.alive():
                if self.tolerate_deaths and name != "router":
                    if self.exit_codes.get(name) is None:
                        self.exit_codes[name] = p.stop()
                        self.deaths.append(f"{name} (exit {self.exit_codes[name]})")
                        self.log.warning("process %s died (exit %d)", name,
                                         self.exit_codes[name])
                    continue
                self.dead = self.dead or name
                raise LaunchError(f"process {name} died (exit {p.returncode()}); the end of "
                                  f"its log ({p.log_path}):\n{p.log_tail(15)}")

    def wait_healthy(self, op: Operator) -> None:
        expected = set(self.processes) - {"router"}
        try:
            op.wait(lambda o: expected <= o.alive, START_TIMEOUT_S, "every process's token",
                    self.check)
        except TimeoutError:
            missing = ", ".join(sorted(expected - op.alive))
            raise LaunchError(f"not up within {START_TIMEOUT_S:g} s: {missing} (see "
                              f"{self.out / 'logs'})") from None
        try:
            op.wait(lambda o: o.mode() == "READY", RUNNING_TIMEOUT_S, "system READY",
                    self.check)
        except TimeoutError:
            status = op.status
            raise LaunchError(f"the system is not READY after {RUNNING_TIMEOUT_S:g} s: " + (
                f"{status['mode']} {status['fault']}".strip() if status else
                "no status from servo_comm")) from None

    def mark_cpu(self) -> None:
        """From now on to the stop, each process's CPU use and context switches are measured
        (`cpu_percent`, `switches_per_s`, over `window_ns`)."""
        self.window_ns = (time.time_ns(), 0)
        self.cycles_ns = (time.monotonic_ns(), 0)
        self.cpu_mark = {name: u for name, p in self.processes.items()
                         if (u := p.usage()) is not None}

    def _take_cpu(self) -> None:
        """Use since `mark_cpu`, per process still the one marked (not restarted)."""
        if self.cpu_mark is None:
            return
        marked, self.cpu_mark = self.cpu_mark, None
        self.window_ns = (self.window_ns[0], time.time_ns())
        self.cycles_ns = (self.cycles_ns[0], time.monotonic_ns())
        for name, before in marked.items():
            p = self.processes.get(name)
            now = None if p is None or p.pid != before.pid else p.usage()
            if now is not None and now.t_s > before.t_s:
                use = now.since(before)
                self.cpu_percent[name] = use.pop("cpu_percent")
                self.switches_per_s[name] = use

    def stop(self, keep: Sequence[str] = ()) -> dict[str, int]:
        """Stop every process (but those in `keep`) in STOP_ORDER; the exit codes so far."""
        self._take_cpu()
        try:
            for name in STOP_ORDER:
                p = self.processes.get(name)
                if p is not None and name not in self.exit_codes and name not in keep:
                    self.exit_codes[name] = p.stop(STOP_TIMEOUT_S.get(name, 5.0))
        finally:
            if self.socket_dir is not None and not keep:
                shutil.rmtree(self.socket_dir)
                self.socket_dir = None
        return self.exit_codes


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("launch", help="run the whole system (router, hardware, 3 boards, "
                       "recorder) through one scenario",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="puma-finger-line",
                   choices=list(launch_scenarios.SCENARIOS), help="what the system does")
    p.add_argument("--duration", type=float, metavar="S",
                   help="run the task this long (default: the scenario's own length; hold: "
                   "until Ctrl-C)")
    p.add_argument("--out", type=Path, metavar="DIR",
                   help="output directory (default: runs/launch-SCENARIO-TIME)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--secure", action="store_true",
                   help="secure the bus: usrpwd logins (one user per role) and the key "
                   "table's access control, default deny")
    p.add_argument("--users", type=Path, metavar="FILE",
                   help=f"the credentials file of --secure (default: {credentials.DEFAULT}; "
                   "created with random passwords, mode 0600, if missing)")
    p.add_argument("--faults", action="store_true",
                   help="enable fault injection (`handarm inject`): every process accepts "
                   "fault commands; in the hold scenario a process that dies is noted, not "
                   "the end, and `handarm inject restart NAME` restarts it")
    p.add_argument("--tls", nargs=3, type=Path, metavar=("CERT", "KEY", "CA"),
                   help="TLS links: the router's certificate and private key (PEM, naming "
                   "localhost) and the CA every other process trusts")
    add_config_options(p)
    p.set_defaults(func=cmd_launch)


def cmd_launch(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be > 0, got {args.duration}")
    if args.users is not None and not args.secure:
        raise ValueError("--users is the credentials file of a secured bus: add --secure")
    out = args.out or Path("runs") / f"launch-{args.scenario}-{time.strftime('%Y%m%d-%H%M%S')}"
    summary = launch(args.scenario, args.config, args.overrides, out, args.duration,
                     plots=not args.no_plots, progress=not args.json,
                     users=(args.users or credentials.DEFAULT) if args.secure else None,
                     tls=None if args.tls is None else TlsFiles(*args.tls), faults=args.faults)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(report.text(summary))
    return 0 if summary["ok"] else 1


Between = Callable[[System, config.Config], dict[str, Any]]


def launch(scenario: str, config_path: Path | None, overrides: Sequence[str], out: Path,
           duration: float | None = None, *, plots: bool = True, progress: bool = True,
           between: Between | None = None, users: Path | None = None,
           tls: TlsFiles | None = None, faults: bool = False) -> dict[str, Any]:
    """Run one scenario on a launched system; the summary (report.summarise + processes).

    `between(system, cfg)` runs once every process but the router has stopped (e.g. the
    latency baseline, on the same router); its dict joins the summary. `users`: a secured
    bus (the router's access control, every process logged in as its role) with this
    credentials file, created if missing; `tls`: TLS links; `faults`: fault injection
    enabled (an interactive scenario then survives a process's death)."""
    base = config.load(config_path, overrides)
    sc = launch_scenarios.build(scenario, base)
    all_overrides = [*sc.overrides, *timing_overrides(base),
                     *(["faults.enabled=true"] if faults else []), *overrides]
    cfg = config.load(config_path, all_overrides)
    check_timing(cfg)
    config_args = ([] if config_path is None else ["--config", str(config_path)]) + [
        a for o in all_overrides for a in ("--set", o)]
    if tls is not None:  # a clear error for a missing file, before anything starts
        session.tls_options(certificate=tls.certificate, private_key=tls.private_key,
                            root_ca=tls.ca)
    if (out / "recording.mcap").exists():
        raise ValueError(f"--out {out}: holds a run already (a recording is never "
                         "overwritten): choose another directory")
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "launch.json", {
        "scenario": scenario, "config": None if config_path is None else str(config_path),
        "overrides": all_overrides, "task": to_toml(sc.task)})
    stop = StopFlag().install()
    system = System(config_args, out, users=None if users is None else credentials.ensure(users),
                    tls=tls, mesh=cfg.bus.mesh, realtime=cfg.realtime)
    line = ProgressLine() if progress else None
    error: str | None = None
    try:
        compile_kernels(cfg, system.log)
        system.start(cfg.bus.deployment)
        info = {**json.loads((out / "launch.json").read_text(encoding="utf-8")),
                "endpoint": system.endpoint, "deployment": cfg.bus.deployment,
                "pid": os.getpid(),  # what `handarm ctl` needs (the path, never a password)
                "users": None if system.users is None else str(system.users),
                "tls_ca": None if tls is None else str(tls.ca)}
        write_json(out / "launch.json", info)
        with session.open_session(system.session_config()) as zs:
            op = Operator(zs, cfg.bus.deployment, sender="operator/launch")
            try:
                if line:
                    line.update("starting processes", 0.0)
                system.wait_healthy(op)
                system.mark_cpu()
                if sc.interactive and duration is None:
                    print(f"handarm launch: steer it with `handarm ctl --run {out} status` "
                          "(estop, reset, task FILE, behaviour NAME); Ctrl-C ends it",
                          file=sys.stderr, flush=True)
                system.tolerate_deaths = faults and sc.interactive  # once up
                _run_task(system, op, sc, duration or sc.duration_s, stop, line)
            except (LaunchError, TimeoutError) as e:
                error = str(e)
            finally:
                op.close()
    except LaunchError as e:
        error = str(e)
    finally:
        codes = system.stop(keep=("router",))
    summary: dict[str, Any] = {"scenario": scenario, "out": str(out)}
    try:
        if between is not None and error is None and system.endpoint:
            summary.update(between(system, cfg))
    except (RuntimeError, ValueError, TimeoutError) as e:
        error = str(e)
    finally:
        codes = system.stop()
    if system.recording.exists():
        try:
            # the latency of the cycles while the processes were measured: healthy to stop
            window = system.cycles_ns if system.cycles_ns[1] else None
            summary.update(report.summarise(system.recording, out if plots else None, cfg,
                                            window))
        except report.ReportError as e:
            error = error or f"recording: {e}"
    summary["processes"] = codes
    summary["cpu_percent"] = system.cpu_percent
    summary["switches_per_s"] = system.switches_per_s
    summary["window_ns"] = list(system.window_ns)
    summary["dead"] = system.dead
    summary["safe_holds"] = system.safe_holds
    summary["deaths"] = system.deaths
    summary["error"] = error
    summary["ok"] = error is None and all(c == 0 for c in codes.values())
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n", encoding="utf-8")
    if error:
        print(f"handarm launch: {error}", file=sys.stderr)
    return summary


def compile_kernels(cfg: config.Config, log: logging.Logger) -> None:
    """Compile (or load from numba's on-disk cache) every kernel of the solver and the
    hardware before any process of the system starts. On a cold cache (a fresh clone)
    compiling takes most of a minute of both cores; done by the kinematics board while the
    emulator ran, it starved the hardware's 1 kHz loop into watchdog trips."""
    started = time.monotonic()
    log.info("loading the compiled kernels (on a fresh clone numba compiles them first: "
             "about a minute, once)")
    emulator.warm_up(cfg)
    force_acq.warm_up()
    kinematics_board.warm_up(replace(cfg.solver, dt=1.0 / cfg.supervisor.kinematics.rate_hz))
    log.info("kernels ready in %.1f s", time.monotonic() - started)


def socket_directory() -> Path:
    """A fresh directory for the router's loop socket and the mesh peers' unix sockets, mode
    0700: only this user's processes can link there (the same boundary as the credentials
    file's 0600); a socket's path must fit the kernel's 108 bytes."""
    path = Path(tempfile.mkdtemp(prefix="handarm-bus-"))
    longest = len(f"{session.peer_socket(path, 'servo_comm', 999)}.lock")  # zenoh's lock file
    if longest > MAX_SOCKET_PATH:
        path.rmdir()
        raise LaunchError(f"the bus's socket directory {path} is too long for a unix socket "
                          f"({longest} > {MAX_SOCKET_PATH} bytes): set TMPDIR to a shorter "
                          "directory")
    return path


def timing_overrides(cfg: config.Config) -> list[str]:
    """The controllers' timing that follows the kinematics rate: below the servo rate they
    interpolate over its period (as the original did over the LSI-11's 28 ms) and their
    watchdog keeps at least 4 periods (within its 200 ms bound). Placed before the user's
    --set options: an explicit setting wins."""
    period = 1.0 / cfg.supervisor.kinematics.rate_hz
    if period <= cfg.emulator.tick_s:
        return []
    watchdog = min(max(cfg.emulator.watchdog_s, 4 * period), 0.2)
    return [f"emulator.setpoint_period_s={period!r}", f"emulator.watchdog_s={watchdog!r}"]


def kinematics_rate(config_path: Path | None, overrides: list[str], rate: float | None
                    ) -> float:
    """The kinematics rate a launch with this configuration runs at: `rate` (a `--rate`), or
    the configuration's; a ValueError before anything starts unless it is > 0 and divides the
    servo rate."""
    cfg = config.load(config_path, overrides)
    rate = cfg.supervisor.kinematics.rate_hz if rate is None else rate
    if not rate > 0:
        raise ValueError(f"--rate must be > 0, got {rate}")
    decimation(rate, cfg.emulator.tick_s)
    return rate


def write_json(path: Path, obj: dict[str, Any]) -> None:
    """`obj` as JSON into `path`, atomically (a temporary file, then a rename): `handarm ctl`,
    `handarm inject` and the tests read these files while the launch runs, never half
    written."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def check_timing(cfg: config.Config) -> None:
    """ValueError for a set-point period longer than the kinematics period: the controllers
    report once per set-point period, and their states pace the kinematics board (it would
    run slower than its rate, its solver's step too short)."""
    period = 1.0 / cfg.supervisor.kinematics.rate_hz
    if cfg.emulator.setpoint_period_s > period * (1 + 1e-9):
        raise ValueError(f"emulator.setpoint_period_s = {cfg.emulator.setpoint_period_s:g} s is "
                         f"longer than the kinematics period {period:g} s (supervisor."
                         "kinematics.rate_hz): the controllers' states pace the kinematics; "
                         "lower the rate to match")


def _run_task(system: System, op: Operator, sc: launch_scenarios.BusScenario,
              duration: float | None, stop: StopFlag, line: ProgressLine | None) -> None:
    """Send the scenario's task and watch it for `duration` (task time; wall-clock time for
    an interactive scenario, which a signal ends normally when `duration` is None)."""
    if sc.tare:
        _request(op, "tare", "")
        time.sleep(0.25)  # 100 samples at 1 kHz, and a margin
    _request(op, "task", to_toml(sc.task))
    op.wait(lambda o: o.diag is not None and o.diag["task"] == sc.task.name
            and o.mode() == "RUNNING", 10.0, f"task {sc.task.name} running", system.check)
    start = time.monotonic()
    held = False
    while not stop.wait(0.05):
        system.check()
        if system.tolerate_deaths:
            system.serve_requests()
        if op.mode() == "SAFE_HOLD" and not held:
            system.safe_holds.append(str(op.status["fault"]))
        held = op.mode() == "SAFE_HOLD"
        if sc.interactive:
            t = time.monotonic() - start
        elif op.mode() == "SAFE_HOLD":
            raise LaunchError(f"the system went to safe hold: {op.status['fault']}")
        else:
            assert duration is not None, "only an interactive scenario runs without an end"
            t = float((op.diag or {}).get("task_t", 0.0))
            if time.monotonic() - start > duration + 30.0:
                raise LaunchError(f"the task's clock stalled at {t:.2f} s of {duration:.2f} "
                                  f"s (system {op.mode() or 'silent'})")
        if duration is None:
            continue
        if line:
            line.update(sc.name, min(t / duration, 1.0))
        if t >= duration:
            return
    if not (sc.interactive and duration is None):
        raise LaunchError(f"interrupted (signal {stop.signal})")


def _request(op: Operator, command: str, argument: str) -> None:
    reply = op.request(command, argument, 10.0)
    if not reply["accepted"]:
        raise LaunchError(f"{command} refused: {reply['detail']}")
