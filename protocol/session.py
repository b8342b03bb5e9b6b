"""Zenoh session setup in one place: configuration, opening and closing, QoS from the key table.

Endpoints are spelled like zenoh's own examples: `--connect tcp/127.0.0.1:7447`,
`--listen tcp/127.0.0.1:7447`. Multicast scouting is OFF by default (tests and separate
deployments must never find each other by accident), gossip too unless asked for.

Always open sessions with `open_session` (a context manager): a session that is never closed
can hang the interpreter at exit (zenoh-python #434, reproduced on 1.10.2).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from collections.abc import Callable, Iterator, MutableMapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from . import credentials, interposer, keys
from .keys import OBSERVER_ROLES, QoS, Stream

MODES = ("peer", "client", "router")
DEFAULT_ROUTER = "tcp/127.0.0.1:7447"  # where clients connect unless told otherwise
# Every session's links. Transmit queues of 16 batches per priority (zenoh's default: 2, and an
# express message is a batch of its own), so that a process descheduled for a millisecond keeps
# its DROP messages; a full queue drops after wait_before_drop (5 ms: the put waits at most
# this, a DROP stream's newest message wins).
MAX_MESSAGE_BYTES = 65536
LINK_CONFIG = {**{f"transport/link/tx/queue/size/{p}": 16 for p in (
    "real_time", "interactive_high", "data_low")},
    "transport/link/tx/queue/congestion_control/drop/wait_before_drop": 5000,
    # no message of the protocol exceeds 16 KiB (schema.max_bytes): a larger one is garbage;
    # zenoh drops a fragmented message above this at the receiving link, before any Python
    # sees it (a flood of large payloads never reaches the router's routing)
    "transport/link/rx/max_message_size": MAX_MESSAGE_BYTES}
# Only the loop holds the bus. A BLOCK message waits at every hop for room in the link's queue,
# and the router's routing thread waits with it: a session that stops reading (a stalled tool,
# any login, any number of them) would hold every loop's messages for up to zenoh's
# block/wait_before_close (5 s). So the loop processes of a host (keys.HARDWARE_ROLES) link to
# their router over a unix socket in an owner-only directory (LOOP_PROTOCOL: only the user who
# launched the system can connect there), and every session that forwards or sends to others
# (the router, mesh peers) sends on every other link as DROP (a zenoh QoS overwrite on egress,
# decided by the link a session came on, which the router knows for certain): a reader over
# the network, whoever it is, loses what it does not read in time, the loop never waits for
# it (docs/decisions.md, "Only the loop holds the bus").
LOOP_PROTOCOL = "unixsock-stream"
PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "unixpipe", "serial",
             "vsock")
ONLY_LOOPS_HOLD = [{
    "id": "only-loops-hold", "link_protocols": [p for p in PROTOCOLS if p != LOOP_PROTOCOL],
    "messages": ["put", "delete"], "flows": ["egress"],
    "overwrite": {"congestion_control": "drop"}}]
# A reader that does not read for a while (starved of CPU, stopped) loses what its link's
# buffers cannot hold. An observer's (the recorder's, a tool's) TCP links get a fixed 4 MiB
# receive buffer (the kernel caps it at net.core.rmem_max and doubles it) instead of the
# kernel's tuning, which keeps a slow reader's buffer small: a longer stall before a loss.
OBSERVER_LINK = {"transport/link/tcp/so_rcvbuf": 4 << 20}
# zenoh's threads. By default a process runs up to five tokio runtimes (rx with 2 worker
# threads, tx, app, acc, net), and a message crosses threads between them: a wake-up each,
# costly on two CPUs. LEAN_RUNTIME hands rx, acc and net over to the app runtime (one worker):
# a process's zenoh work is two threads, app (reads, routes, delivers, runs the API) and tx
# (writes). Reading and writing stay on separate threads: on one, a router whose reading blocks
# on a full BLOCK queue can never drain it. zenoh reads ZENOH_RUNTIME (RON) once, when the
# process's first session opens; a value the user set is kept (e.g. more worker threads on a
# larger machine).
ZENOH_RUNTIME = "ZENOH_RUNTIME"
LEAN_RUNTIME = "(rx: (handover: app), acc: (handover: app), net: (handover: app))"


class SessionError(RuntimeError):
    """A session could not be opened (zenoh's own message included)."""


def use_lean_runtime(environ: MutableMapping[str, str] = os.environ) -> str:
    """zenoh's runtimes on two threads (LEAN_RUNTIME) unless ZENOH_RUNTIME is set: call
    before the process's first session opens (a process entry point: its children inherit
    it). Returns the setting in force."""
    return environ.setdefault(ZENOH_RUNTIME, LEAN_RUNTIME)


def _check_endpoint(endpoint: str, what: str) -> str:
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise ValueError(f"{what} endpoint {endpoint!r}: spell it like tcp/127.0.0.1:7447")
    proto = endpoint.split("/", 1)[0]
    if proto not in PROTOCOLS:
        raise ValueError(f"{what} endpoint {endpoint!r}: unknown protocol {proto!r} "
                         f"(one of {', '.join(PROTOCOLS)})")
    return endpoint


def make_config(mode: str = "client", connect: Sequence[str] = (),
                listen: Sequence[str] = (), *, multicast_scouting: bool = False,
                gossip: bool = False, user: str | None = None, password: str | None = None,
                timestamping: bool | None = None, exit_on_failure: bool | None = None,
                connect_timeout_ms: int | None = None, observer: bool = False,
                extra: dict[str, Any] | None = None) -> zenoh.Config:
    """A zenoh.Config for this project.

    - `mode`: "peer", "client" or "router"; `connect`/`listen`: endpoints such as
      "tcp/127.0.0.1:7447" (empty `listen`: zenoh's default for the mode: a router listens on
      tcp/[::]:7447, a peer on a random port, a client nowhere).
    - `multicast_scouting`, `gossip`: off unless asked for.
    - `user`/`password`: usrpwd credentials (transport.auth.usrpwd), both or neither.
    - `timestamping`: attach Zenoh HLC timestamps to what this session publishes (None: zenoh's
      default, on for routers only).
    - `exit_on_failure`/`connect_timeout_ms`: fail `zenoh.open` when the connect endpoints are
      unreachable (a client does by default, at once; a peer keeps retrying unless set).
    - `observer`: a session that watches and steers but runs no loop (keys.OBSERVER_ROLES):
      its TCP links get a larger receive buffer (OBSERVER_LINK). A router or a peer sends
      DROP on every link but the loop's unix sockets (ONLY_LOOPS_HOLD).
    - `extra`: any other config path -> value (JSON-serialisable), e.g.
      {"transport/link/tx/lease": 500}.
    """
    if mode not in MODES:
        raise ValueError(f"zenoh mode {mode!r}: one of {', '.join(MODES)}")
    if isinstance(connect, str) or isinstance(listen, str):
        raise TypeError("connect and listen are lists of endpoints, not one string")
    if (user is None) != (password is None):
        raise ValueError("usrpwd credentials need both user and password")
    conf = zenoh.Config()

    def put(path: str, value: Any) -> None:
        conf.insert_json5(path, json.dumps(value))

    put("mode", mode)
    if connect:
        put("connect/endpoints", [_check_endpoint(e, "connect") for e in connect])
    if listen:
        put("listen/endpoints", [_check_endpoint(e, "listen") for e in listen])
    put("scouting/multicast/enabled", bool(multicast_scouting))
    put("scouting/gossip/enabled", bool(gossip))
    if user is not None:
        put("transport/auth/usrpwd/user", user)
        put("transport/auth/usrpwd/password", password)
    if timestamping is not None:
        put("timestamping/enabled", bool(timestamping))
    if exit_on_failure is not None:
        put("connect/exit_on_failure", bool(exit_on_failure))
    if connect_timeout_ms is not None:
        put("connect/timeout_ms", int(connect_timeout_ms))
    if mode != "client":  # it sends to others: only the loop's links may hold it
        put("qos/network", ONLY_LOOPS_HOLD)
    for path, value in {**LINK_CONFIG, **(OBSERVER_LINK if observer else {}),
                        **(extra or {})}.items():
        put(path, value)
    return conf


def tls_options(*, certificate: Path | None = None, private_key: Path | None = None,
                root_ca: Path | None = None) -> dict[str, str]:
    """make_config `extra` entries of TLS (tls/HOST:PORT endpoints): a listener's certificate
    and private key (PEM), and the CA a connecting session trusts (zenoh's default is Mozilla's
    roots, which never sign a test CA)."""
    if (certificate is None) != (private_key is None):
        raise ValueError("TLS: a listener needs both its certificate and its private key")
    out = {}
    for path, name in ((certificate, "listen_certificate"), (private_key, "listen_private_key"),
                       (root_ca, "root_ca_certificate")):
        if path is not None:
            if not path.is_file():
                raise ValueError(f"TLS {name.replace('_', ' ')}: no file {path}")
            out[f"transport/link/tls/{name}"] = str(path.resolve())
    return out


@contextmanager
def open_session(config: zenoh.Config) -> Iterator[zenoh.Session]:
    """Open a session and close it on every exit path (exceptions included).

    Raises SessionError when zenoh cannot open it (e.g. a client whose router is unreachable:
    zenoh fails at once with "Unable to connect to any of [...]").
    """
    try:
        session = zenoh.open(config)
    except zenoh.ZError as e:
        raise SessionError(f"cannot open the zenoh session ({_describe(config)}): {e}") from e
    try:
        yield session
    finally:
        session.close()


def _describe(config: zenoh.Config) -> str:
    try:
        mode = json.loads(config.get_json("mode")) or "peer"
        connect = json.loads(config.get_json("connect/endpoints")) or []
    except Exception:  # only decoration of the message
        return "see the zenoh config"
    if isinstance(connect, dict):  # per-mode endpoints
        connect = connect.get(mode, [])
    return f"mode {mode}, connect {', '.join(connect) or 'none'}"


# --------------------------------------------------------------------------------------------
# QoS from the key table


def publisher_options(qos: QoS) -> dict[str, Any]:
    """declare_publisher keyword arguments of a QoS row."""
    return {"priority": getattr(zenoh.Priority, qos.priority),
            "congestion_control": getattr(zenoh.CongestionControl, qos.congestion),
            "express": qos.express}


def receive_handler(qos: QoS) -> zenoh.handlers.RingChannel[Any] | zenoh.handlers.FifoChannel[Any]:
    """The channel a subscriber of this QoS receives through: ring (newest `depth`) or fifo."""
    if qos.receive == "ring":
        return zenoh.handlers.RingChannel(qos.depth)
    if qos.receive == "fifo":
        return zenoh.handlers.FifoChannel(qos.depth)
    raise ValueError(f"unknown receive mode {qos.receive!r}")


def declare_publisher(session: zenoh.Session, stream: Stream, key_expr: str
                      ) -> zenoh.Publisher | interposer.InterposedPublisher:
    """A publisher on a concrete key of `stream` (keys.key(...)) with the stream's QoS; wrapped
    by the message-fault interposer while one is installed in the process (interposer.py)."""
    if stream.schema is None:
        raise ValueError(f"{stream.key} is a liveliness token: use declare_token")
    publisher = session.declare_publisher(key_expr, **publisher_options(stream.qos))
    faults = interposer.installed()
    return publisher if faults is None else faults.wrap(publisher, stream, key_expr)


def declare_subscriber(session: zenoh.Session, stream: Stream, key_expr: str
                       ) -> zenoh.Subscriber[Any]:
    """A subscriber on a key (or keys.wildcard(...)) of `stream`, with its receive channel.

    Receive with `sub.recv()` (blocking) on the loop thread; drain fifo subscribers promptly:
    an undrained FifoChannel stalls the session's whole reception.
    """
    if stream.schema is None:
        raise ValueError(f"{stream.key} is a liveliness token: use "
                         "session.liveliness().declare_subscriber")
    return session.declare_subscriber(key_expr, receive_handler(stream.qos))


def declare_token(session: zenoh.Session, key_expr: str) -> zenoh.LivelinessToken:
    """A liveliness token (ctrl/<c>/alive, proc/<role>/alive): alive while the session is."""
    return session.liveliness().declare_token(key_expr)


def wait_token(session: zenoh.Session, key_expr: str, timeout_s: float,
               waiting: Callable[[], bool] = lambda: True) -> bool:
    """Until a token on `key_expr` is seen (True), `timeout_s` passes or `waiting()` turns
    False (False): e.g. a process's proc/<role>/alive, while that process is alive."""
    end = time.monotonic() + timeout_s
    while waiting() and time.monotonic() < end:
        if any(True for _ in session.liveliness().get(key_expr, timeout=1.0)):
            return True
    return False


@dataclass(frozen=True)
class Bus:
    """A session on one deployment: every declaration by its row of the key table.

        bus = Bus(zs, "default")
        pub = bus.publisher(keys.CTRL_SETPOINT, controller="puma")
        sub = bus.subscriber(keys.CTRL_STATE)           # every controller's (a wildcard)
        token = bus.token(keys.PROC_ALIVE, role="kinematics")

    A key's placeholder left open ({controller}, {role}) subscribes to all of its keys; a
    publisher or a token needs a concrete key (keys.key says what is missing).
    """

    session: zenoh.Session
    deployment: str

    def key(self, stream: Stream, controller: str | None = None, role: str | None = None
            ) -> str:
        return keys.key(self.deployment, stream, controller, role)

    def subscription(self, stream: Stream, controller: str | None = None,
                     role: str | None = None) -> str:
        """The key of `stream`, or its wildcard where a placeholder is left open."""
        if (stream.per_controller and controller is None) or \
                ("{role}" in stream.key and role is None):
            return keys.wildcard(self.deployment, stream)
        return self.key(stream, controller, role)

    def publisher(self, stream: Stream, controller: str | None = None,
                  role: str | None = None) -> zenoh.Publisher | interposer.InterposedPublisher:
        return declare_publisher(self.session, stream, self.key(stream, controller, role))

    def subscriber(self, stream: Stream, controller: str | None = None,
                   role: str | None = None) -> zenoh.Subscriber[Any]:
        return declare_subscriber(self.session, stream,
                                  self.subscription(stream, controller, role))

    def token(self, stream: Stream, controller: str | None = None, role: str | None = None
              ) -> zenoh.LivelinessToken:
        if stream.schema is not None:
            raise ValueError(f"{stream.key} is not a liveliness token")
        return declare_token(self.session, self.key(stream, controller, role))


# --------------------------------------------------------------------------------------------
# Command line


def add_session_arguments(parser: argparse.ArgumentParser) -> None:
    """--mode, --connect ENDPOINT (repeatable), --listen ENDPOINT (repeatable)."""
    g = parser.add_argument_group("zenoh session")
    g.add_argument("--mode", "-m", choices=MODES,
                   help="zenoh session mode (default: client; with --listen: peer)")
    g.add_argument("--connect", "-e", metavar="ENDPOINT", action="append", default=None,
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable; "
                   f"default for a client: {DEFAULT_ROUTER})")
    g.add_argument("--listen", "-l", metavar="ENDPOINT", action="append", default=None,
                   help="endpoint to listen on, e.g. tcp/127.0.0.1:7447 (repeatable)")
    g.add_argument("--users", type=Path, metavar="FILE",
                   help="a secured bus: log in as this process's role with its password "
                   "from this credentials file (protocol/credentials.py)")
    g.add_argument("--tls-ca", type=Path, metavar="FILE",
                   help="TLS endpoints (tls/HOST:PORT): the CA certificate (PEM) to trust")


def peer_options(listen: Sequence[str] | None, users: Path | None) -> dict[str, Any]:
    """make_config keyword arguments of a peer (a mesh member, deploy/README.md): it links to
    the endpoints it is given (the router and the other peers: no gossip), fails at once if
    one is unreachable, and with `users` requires of every peer that links to it a login of
    that file. A peer must say where it listens: zenoh's default, tcp/[::]:0, opens it to any
    network host, around the router's access control."""
    if not listen:
        raise ValueError("a peer needs --listen ENDPOINT, e.g. unixsock-stream//run/x.sock "
                         "(zenoh's default listens on every interface)")
    extra = {} if users is None else {
        "transport/auth/usrpwd/dictionary_file": str(users.resolve())}
    return {"exit_on_failure": True, "extra": extra}


def peer_socket(directory: Path, role: str, start: int) -> Path:
    """The unix socket a mesh member listens on: one per role and start (a restarted process
    never takes its predecessor's)."""
    return directory / f"{role}.{start}.sock"


def peer_arguments(socket: Path, links: Sequence[Path]) -> list[str]:
    """A mesh member's command-line session options: a peer listening on `socket`, linked to
    the members listening on `links` (add the router's --connect)."""
    return ["--mode", "peer", "--listen", f"unixsock-stream/{socket}",
            *[a for link in links for a in ("--connect", f"unixsock-stream/{link}")]]


def session_mode(args: argparse.Namespace) -> str:
    """The zenoh mode of add_session_arguments' options: --mode, else peer with --listen, else
    client. A client listens nowhere (zenoh ignores its listen endpoints), so a --listen alone
    implies the mode that listens as a member of the bus, as in zenoh's own examples
    (`z_sub -l ENDPOINT` is a peer); with --mode client it is an error naming the fix."""
    if args.mode is None:
        return "peer" if args.listen else "client"
    if args.mode == "client" and args.listen:
        raise ValueError("--listen with --mode client: a client listens nowhere; drop --mode "
                         "client (--listen alone makes a peer) or drop --listen")
    return str(args.mode)


def config_from_args(args: argparse.Namespace, role: str | None = None, **kwargs: Any
                     ) -> zenoh.Config:
    """make_config from add_session_arguments' options (kwargs: make_config's others); with
    --users, logged in as `role`; a peer (session_mode): peer_options."""
    mode = session_mode(args)
    connect = args.connect
    if connect is None:
        connect = [DEFAULT_ROUTER] if mode == "client" else []
    if args.users is not None:
        if role is None:
            raise ValueError("--users: this command has no role to log in as (it runs on an "
                             "open bus): drop --users")
        kwargs.update(user=role, password=credentials.password(args.users, role))
    if mode == "peer":  # the caller's own options win
        peer = peer_options(args.listen, args.users)
        kwargs = {**peer, **kwargs, "extra": {**peer["extra"], **kwargs.get("extra", {})}}
    if args.tls_ca is not None:
        kwargs["extra"] = {**kwargs.get("extra", {}), **tls_options(root_ca=args.tls_ca)}
    kwargs.setdefault("observer", role in OBSERVER_ROLES)
    return make_config(mode, connect, args.listen or [], **kwargs)
