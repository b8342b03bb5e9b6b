"""`handarm ctl` against a launched system (real router, real processes), as a user steers it.

One run: `handarm launch --scenario hold` (interactive); then `ctl task` (a finger-first line
slow enough that the finger alone moves for ~5 s), `ctl behaviour arm-only`, `ctl estop`,
`ctl reset`, and Ctrl-C. What the joints did is read back from the recording, tick by tick.
"""

from __future__ import annotations

import contextlib
import io
import itertools
import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh
from test_launch import CI  # tests/bus is on the path

from handarm.cli import main
from handarm.deploy.faults import suite
from handarm.deploy.ops.operator import Operator
from handarm.deploy.record import reader
from handarm.kinematics import models
from handarm.protocol import codec, credentials, keys, rate_limits, session
from handarm.protocol import messages as msg
from handarm.supervisor.board_params import KinematicsParams
from handarm.supervisor.task import Task, to_toml

HANDARM = [sys.executable, "-m", "handarm.cli"]
TIMEOUT_S = 300
ARM, FINGER = slice(0, 6), slice(6, 9)
STILL = 1e-9  # rad/s: a joint the projector blocks does not move at all
DT = 1e-3  # the servo tick
EVERY = round(1.0 / (KinematicsParams().rate_hz * DT))  # ticks per kinematics cycle


def run_ctl(run: Path, *args: str) -> tuple[int, dict[str, Any]]:
    """`handarm ctl --run RUN --json ARGS`, the command's own entry point, in this process.
    Not as a new process: a Python interpreter starting beside the loop on CI's two shared
    cores has stalled the boards past the watchdog (100-200 ms; the stop notes), which is a
    finding for the fault suite, not what this test is about."""
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(["ctl", "--run", str(run), "--json", *args])
    text = out.getvalue()
    return code, json.loads(text) if text.strip() else {}


def ctl(run: Path, *args: str) -> dict[str, Any]:
    code, out = run_ctl(run, *args)
    assert code == 0 and out.get("ok"), (args, out)
    return out


def wait_running(run: Path, proc: subprocess.Popen[str]) -> None:
    end = time.monotonic() + TIMEOUT_S
    while not (run / "launch.json").exists() or "endpoint" not in json.loads(
            (run / "launch.json").read_text()):
        assert proc.poll() is None and time.monotonic() < end, "the launch did not start"
        time.sleep(0.2)
    while True:
        code, status = run_ctl(run, "status")
        mode = status.get("mode") if code == 0 else None
        if mode == "RUNNING":
            return
        assert mode != "SAFE_HOLD", status
        assert proc.poll() is None and time.monotonic() < end, "the system is not RUNNING"
        time.sleep(0.5)


@dataclass
class Launched:
    """A launched hold: its process and endpoint; after it ended, its summary and stderr."""

    proc: subprocess.Popen[str]
    endpoint: str = ""
    summary: dict[str, Any] = field(default_factory=dict)
    stderr: str = ""


@contextlib.contextmanager
def running_hold(run: Path, *options: str) -> Iterator[Launched]:
    """`handarm launch --scenario hold OPTIONS` into `run`, RUNNING; on leaving, Ctrl-C (which
    ends an interactive run normally) and its end, which must be a clean exit."""
    proc = subprocess.Popen([*HANDARM, "launch", "--scenario", "hold", "--out", str(run),
                             "--json", "--no-plots", *options, *CI],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    launched = Launched(proc)
    try:
        wait_running(run, proc)
        launched.endpoint = json.loads((run / "launch.json").read_text())["endpoint"]
        yield launched
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        stdout, launched.stderr = proc.communicate(timeout=TIMEOUT_S)
    assert proc.returncode == 0, launched.stderr[-3000:]
    launched.summary = json.loads(stdout)


def read_back(path: Path) -> tuple[dict[int, Any], dict[int, Any], dict[int, Any],
                                   dict[int, Any]]:
    """{tick: message} of sys/state, sys/setpoint, sys/diag and truth in the recording."""
    states, setpoints, diags, truth = {}, {}, {}, {}
    for topic, _, m in reader.messages(path):
        if topic.endswith("/sys/state"):
            states[m["tick"]] = m
        elif topic.endswith("/sys/setpoint"):
            setpoints[m["tick"]] = m
        elif topic.endswith("/sys/diag"):
            diags[m["tick"]] = m
        elif topic.endswith("/truth"):
            truth.update((row["tick"], row) for row in msg.truth_rows(m))
    return states, setpoints, diags, truth


def test_ctl_changes_behaviour_estop_holds_reset_resumes_without_a_jump(tmp_path: Path
                                                                        ) -> None:
    run = tmp_path / "run"
    line = tmp_path / "line.toml"
    line.write_text(to_toml(Task(name="slow-line", kind="line", behaviour="finger-first",
                                 length_m=0.15, duration_s=20.0, hold_s=1.0)))
    proc = subprocess.Popen([*HANDARM, "launch", "--scenario", "hold", "--out", str(run),
                             "--json", "--no-plots", *CI],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_running(run, proc)
        assert ctl(run, "task", str(line))["detail"].startswith("task slow-line")
        time.sleep(1.0)
        assert ctl(run, "behaviour", "arm-only")["mode"] == "RUNNING"
        time.sleep(1.0)
        assert ctl(run, "estop", "pytest")["mode"] == "SAFE_HOLD"
        time.sleep(1.0)
        status = ctl(run, "status")
        assert status["mode"] == "SAFE_HOLD" and status["fault"] == "operator estop"
        assert {c["mode"] for c in status["controllers"].values()} == {"SAFE_HOLD"}
        assert ctl(run, "reset")["mode"] in ("READY", "RUNNING")
        time.sleep(1.5)
        assert ctl(run, "status")["task"]["name"] == "slow-line"
        proc.send_signal(signal.SIGINT)  # Ctrl-C ends an interactive run normally
        stdout, stderr = proc.communicate(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:  # a failed step: stop the system in order, then give up
            proc.send_signal(signal.SIGINT)
            try:
                proc.communicate(timeout=90)
            except subprocess.TimeoutExpired:
                proc.kill()  # its children get SIGTERM (processes._die_with_parent)
                proc.communicate()
    assert proc.returncode == 0, stderr[-3000:]
    summary = json.loads(stdout)
    assert set(summary["processes"].values()) == {0}
    # the router may drop a DROP-stream message on its way to the recorder on saturated cores
    # (test_launch.py's rule: at most 0.1 %; its line test holds the acceptance's zero)
    r = summary["recording"]
    assert r["sequence_gaps"] <= 1e-3 * r["messages"]
    states, setpoints, diags, truth = read_back(run / "recording.mcap")
    ticks = np.array(sorted(states))
    mode = {t: states[t]["mode"] for t in ticks}
    # the estop's safe hold (the run ends in another one: the launch stops kinematics first)
    hold_start = next(t for t in ticks if mode[t] == "SAFE_HOLD")
    hold_end = next(t for t in ticks if t > hold_start and mode[t] != "SAFE_HOLD") - 1
    assert all(mode[t] == "SAFE_HOLD" for t in ticks if hold_start <= t <= hold_end)
    qdot = {t: np.asarray(setpoints[t]["qdot"]) for t in setpoints}

    # finger-first, before the latch: the finger alone moves, the Puma is still
    first = [t for t, d in diags.items() if d["task"] == "slow-line"
             and d["behaviour"] == "finger-first" and not d["latched"]]
    assert len(first) > 100  # of ~250 in its second at 250 Hz (a shared machine runs slower)
    assert max(np.abs(qdot[t][ARM]).max() for t in first) < STILL
    assert max(np.abs(qdot[t][FINGER]).max() for t in first) > 1e-3
    # arm-only (P_P) from the next cycle on: the finger is blocked, the Puma moves
    arm = [t for t, d in diags.items() if d["behaviour"] == "arm-only" and t < hold_start]
    assert len(arm) > 100 and min(arm) > max(first)
    assert max(np.abs(qdot[t][FINGER]).max() for t in arm) < STILL
    assert max(np.abs(qdot[t][ARM]).max() for t in arm) > 1e-3

    # estop: no set-point while held; the joints come to rest and stay there
    assert not [t for t in setpoints if hold_start <= t <= hold_end]
    assert hold_end - hold_start > 500
    # (the true joint positions: an encoder count is up to 1.2 mrad, and may flicker), until
    # the reset (the controllers are READY a supervision period before the system says so)
    rest = np.array([truth[t]["q"] for t in truth if hold_start + 300 <= t <= hold_end - 50])
    assert len(rest) > 100 and np.abs(rest - rest[0]).max() < 1e-3  # rad

    # reset: the first set-point is the held position, then no jump and no lurch
    after = sorted(t for t in setpoints if t > hold_end)
    assert len(after) > 100  # at 250 Hz: ~1.8 s of set-points
    t0 = after[0]
    q_held = np.asarray(states[t0]["q_cmd"])
    assert np.abs(np.asarray(setpoints[t0]["q"]) - q_held).max() < 1e-4
    qdot_max = models.get("hand-arm").qdot_max
    early = [t for t in after if t < t0 + 500]
    assert max(np.abs(qdot[t] / qdot_max).max() for t in early) < 0.5
    # the held position goes out while READY, then the task steps again (RUNNING)
    stepped = sorted(t for t in diags if t > hold_end)
    assert all(np.all(qdot[t] == 0.0) for t in after if t < stepped[0])
    assert diags[stepped[0]]["e_norm"] < 5e-4  # x_d starts at the held position
    # ... and the line goes on from where it stopped, under arm-only
    assert diags[stepped[-1]]["task_t"] > diags[stepped[0]]["task_t"] + 0.5
    assert diags[stepped[-1]]["behaviour"] == "arm-only"
    # every set-point step after the reset, as a fraction of the joint's velocity limit
    steps = [(np.abs(np.asarray(setpoints[b]["q"]) - np.asarray(setpoints[a]["q"]))
              / (max(b - a, EVERY) * DT * qdot_max)).max()  # a late cycle: one tick after
             for a, b in itertools.pairwise(after)]
    assert max(steps) < 0.5


def test_a_flood_on_the_operator_key_stalls_no_board(tmp_path: Path) -> None:
    """20,000 garbage payloads on ops/command at once. force_acq and kinematics drain that key
    from a loop that waits on another input (sensor samples, states): a full FIFO on it would
    stall their session's whole reception, and the input they wait for with it (seen: force_acq
    stopped and never answered again). The system keeps running and force_acq answers."""
    run = tmp_path / "run"
    with running_hold(run) as launched:
        with session.open_session(session.make_config("client", [launched.endpoint])) as zs:
            pub = zs.declare_publisher("handarm/default/ops/command")
            for i in range(20_000):
                pub.put(b"\xc1" * (8 + i % 8))  # never a msgpack map
            pub.undeclare()
        time.sleep(1.0)
        assert ctl(run, "tare")["detail"].startswith("tare over the next")
        status = ctl(run, "status")
        assert status["mode"] == "RUNNING", status
    assert launched.summary["safe_holds"] == []


def test_a_foreign_epoch_set_point_is_refused_and_a_reset_resumes(tmp_path: Path) -> None:
    """One set-point equal to servo_comm's newest, under servo_comm's own name but another
    epoch (a client that restarted, or one that pretends to be it): the controller refuses it
    and counts it, never adopts it, and stays RUNNING under servo_comm; after an estop, the
    reset resumes it under servo_comm again. The controller's statuses are read back from the
    recording (a plain client's subscription may miss some: the router never waits for it)."""
    run = tmp_path / "run"
    with running_hold(run) as launched:
        with session.open_session(session.make_config("client", [launched.endpoint])) as zs:
            bus = session.Bus(zs, "default")
            sub = bus.subscriber(keys.CTRL_SETPOINT, "puma")
            real = codec.decode(msg.SETPOINT, sub.recv().payload.to_bytes(),
                                msg.CONTROLLER_JOINTS["puma"])
            rogue = codec.Encoder(msg.SETPOINT, real["sender"], epoch=real["epoch"] + 1,
                                  joints=msg.CONTROLLER_JOINTS["puma"])
            bus.publisher(keys.CTRL_SETPOINT, "puma").put(rogue.encode(
                {"controller": "puma", "q": real["q"], "qdot": real["qdot"]},
                origin_ns=real["origin_ns"]))
        time.sleep(1.0)  # ten statuses
        assert ctl(run, "status")["mode"] == "RUNNING"
        # an estop, then the reset: servo_comm owns the set-points again, RUNNING
        assert ctl(run, "estop", "pytest")["mode"] == "SAFE_HOLD"
        assert ctl(run, "reset")["mode"] in ("READY", "RUNNING")
        wait_running(run, launched.proc)
        time.sleep(0.5)
    holds = launched.summary["safe_holds"]
    assert len(holds) == 1 and "estop" in holds[0], holds  # the estop's, none from the rogue
    statuses = [m for topic, _, m in reader.messages(run / "recording.mcap")
                if topic.endswith("/ctrl/puma/status")]
    owners = {(m["owner"], m["owner_epoch"]) for m in statuses if m["mode"] == "RUNNING"}
    assert owners == {(real["sender"], real["epoch"])}, owners  # the rogue never owned it
    foreign = [m["rejected_foreign"] for m in statuses]
    assert foreign[-1] == 1 and foreign == sorted(foreign), foreign
    # RUNNING from the rogue set-point to the estop: the first status counting it is RUNNING
    first = next(m for m in statuses if m["rejected_foreign"] == 1)
    assert first["mode"] == "RUNNING" and first["fault"] == "none"
    modes = [m["mode"] for m in statuses[statuses.index(first):]]
    assert modes[-1] in ("RUNNING", "SAFE_HOLD") and "RUNNING" in modes[modes.index("READY"):]


def _reply_to(sub: Any, sender: str, seq: int) -> dict[str, Any]:
    """The OperatorReply to (sender, seq) among the replies `sub` receives (the fault suite's
    own lookup)."""
    reply = suite.reply_to(sub, sender, seq)
    assert reply is not None, f"no reply to {sender} seq {seq}"
    return reply


def _drain(sub: Any) -> None:
    while sub.try_recv() is not None:
        pass


def _reset(op: Operator) -> dict[str, Any]:
    """A reset taken (retried until every controller is at standstill), then RUNNING."""
    end = time.monotonic() + 10.0
    while (reply := op.request("reset", "", 5.0))["accepted"] is False:
        assert "cannot reset" in reply["detail"] and time.monotonic() < end, reply
        time.sleep(0.2)
    op.wait(lambda o: o.mode() == "RUNNING", 10.0, "the system RUNNING")
    return reply


def _reasons(schema: Any, payloads: list[bytes]) -> dict[str, int]:
    """How many of `payloads` a receiver refuses, per reason."""
    reasons: dict[str, int] = {}
    for payload in payloads:
        try:
            codec.decode(schema, payload)
        except codec.ProtocolError as e:
            reasons[e.reason] = reasons.get(e.reason, 0) + 1
    return reasons


def _refused(op: Operator, role: str) -> tuple[int, dict[str, int]]:
    """(accepted, {reason: count}) of the newest InputStatus of `role` after this call."""
    with op.lock:
        op.inputs.pop(role, None)
    op.wait(lambda o: role in o.inputs, 3.0, f"{role}'s input status")
    with op.lock:
        m = op.inputs[role]
    return m["accepted"], dict(zip(msg.REJECT_REASONS, (int(n) for n in m["rejected"]),
                                   strict=True))


def test_replayed_and_older_commands_are_refused_and_malformed_inputs_counted(
        tmp_path: Path) -> None:
    """The exact bytes of an earlier estop, an estop of an older epoch and, in a later hold, the
    bytes of an earlier reset are refused, each with a reply, and change nothing; a reset under
    another sender name with the earlier hold's nonce too. Then 28 malformed payloads on each
    of sys/setpoint and sys/state: servo_comm counts exactly that many, by reason, on
    proc/<role>/inputs; kinematics and force_acq count those they read (a newest-wins input:
    one that a newer state overwrote first was never read)."""
    run = tmp_path / "run"
    with running_hold(run) as launched, session.open_session(
            session.make_config("client", [launched.endpoint])) as zs:
        bus = session.Bus(zs, "default")
        op = Operator(zs, "default", sender="operator/pytest")
        sent = bus.subscriber(keys.OPS_COMMAND)  # this session's own commands, as sent
        replies = bus.subscriber(keys.OPS_REPLY)
        raw_ops = zs.declare_publisher(bus.key(keys.OPS_COMMAND))
        try:
            _, before = _refused(op, "servo_comm")
            assert op.request("estop", "pytest")["accepted"]
            estop = sent.recv().payload.to_bytes()
            op.wait(lambda o: o.mode() == "SAFE_HOLD", 5.0, "safe hold")
            nonce = op.status["reset_nonce"] if op.status else 0
            assert _reset(op)["accepted"] and nonce != 0
            reset = next(s.payload.to_bytes() for s in iter(sent.try_recv, None)
                         if codec.decode(msg.OPERATOR_COMMAND, s.payload.to_bytes())["command"]
                         == "reset")
            # 1. the estop's bytes again, and an estop of an older epoch: refused, RUNNING
            _drain(replies)
            raw_ops.put(estop)
            r = _reply_to(replies, "operator/pytest", 1)
            assert not r["accepted"] and "replayed or reordered" in r["detail"], r
            older = codec.Encoder(msg.OPERATOR_COMMAND, "operator/pytest",
                                  epoch=op._enc.epoch - 1, first_seq=1000)
            raw_ops.put(older.encode({"command": "estop", "argument": "old", "nonce": 0}))
            r = _reply_to(replies, "operator/pytest", 1000)
            assert not r["accepted"] and "replayed or reordered" in r["detail"], r
            time.sleep(0.5)
            assert op.mode() == "RUNNING", op.status
            # 2. a later hold: the earlier reset's bytes, and its nonce under a new name
            assert op.request("estop", "pytest again")["accepted"]
            op.wait(lambda o: o.mode() == "SAFE_HOLD", 5.0, "safe hold")
            time.sleep(0.5)  # at standstill: a reset with the right nonce would be taken
            _drain(replies)
            raw_ops.put(reset)
            seq = codec.decode(msg.OPERATOR_COMMAND, reset)["seq"]
            r = _reply_to(replies, "operator/pytest", seq)
            assert not r["accepted"] and "replayed or reordered" in r["detail"], r
            forged = codec.Encoder(msg.OPERATOR_COMMAND, "operator/replayer")
            raw_ops.put(forged.encode({"command": "reset", "argument": "", "nonce": nonce}))
            r = _reply_to(replies, "operator/replayer", 1)
            assert not r["accepted"] and f"nonce {nonce} is not" in r["detail"], r
            time.sleep(0.5)
            assert op.mode() == "SAFE_HOLD", op.status
            _reset(op)
            _, after = _refused(op, "servo_comm")
            assert after["stale"] - before["stale"] == 3, (before, after)
            # 3. malformed board inputs, counted by reason, exactly
            counts = {role: _refused(op, role)[1] for role in ("servo_comm", "kinematics",
                                                                "force_acq")}
            bad = [b"\xc1" * 12, codec.seal(msgpack.packb({"v": 1})), b"\x80" * 5000,
                   b""] * 7  # 28
            setpoint = zs.declare_publisher(bus.key(keys.SYS_SETPOINT))
            for payload in bad:  # paced: this network writer is bounded at 2x the loop's rate
                setpoint.put(payload)
                time.sleep(0.01)
            states = bus.subscriber(keys.SYS_STATE)
            state = zs.declare_publisher(bus.key(keys.SYS_STATE))
            for payload in bad:  # each just after a real state (not after our own, which
                while _reasons(msg.SYSTEM_STATE, [states.recv().payload.to_bytes()]):
                    pass  # this session receives too): none overwritten unread
                state.put(payload)
            time.sleep(0.3)
            for role, schema in (("servo_comm", msg.JOINT_SETPOINT),
                                 ("kinematics", msg.SYSTEM_STATE),
                                 ("force_acq", msg.SYSTEM_STATE)):
                _, now = _refused(op, role)
                new = {r: n - counts[role][r] for r, n in now.items() if n != counts[role][r]}
                expected = _reasons(schema, bad)
                if role == "servo_comm":  # sys/setpoint: a FIFO, every message the router
                    # passed of this network writer (paced under its bound: all but one that
                    # a delay bunched with the one before it)
                    assert all(new[r] <= expected.get(r, 0) for r in new), (role, new)
                    assert sum(new.values()) >= 0.9 * len(bad), (role, new)
                else:  # sys/state: the newest state, a ring of one (SPEC.md, "Quality of
                    # service"): a payload a newer state overwrote was never read, nor counted
                    assert all(new[r] <= expected.get(r, 0) for r in new), (role, new)
                    assert sum(new.values()) >= 1, (role, new)
            assert op.mode() == "RUNNING", op.status
        finally:
            op.close()
    holds = launched.summary["safe_holds"]  # as the launch saw them live (it may miss one)
    assert holds and all("estop" in h for h in holds), holds
    statuses = [m for topic, _, m in reader.messages(run / "recording.mcap")
                if topic.endswith("/sys/status") and reader.has_header(m)]
    entered = [b["fault"] for a, b in itertools.pairwise(statuses)
               if b["mode"] == "SAFE_HOLD" != a["mode"]]
    # the two estops, then at most the stop's own (its first board to go); no other hold
    assert entered[:2] == ["operator estop"] * 2 and len(entered) <= 3, entered


STALL_S = 20.0
FLOOD_S = 5.0


def _puma_refused(run: Path) -> int:
    """The Puma controller's refused set-points (stale and foreign), from `ctl status`'s
    newest ControllerStatus as the operator sees it."""
    with session.open_session(session.make_config(
            "client", [json.loads((run / "launch.json").read_text())["endpoint"]],
            user="operator", password=credentials.password(
                Path(json.loads((run / "launch.json").read_text())["users"]), "operator"))) \
            as zs:
        op = Operator(zs, "default", sender="operator/pytest")
        try:
            op.wait(lambda o: "puma" in o.controllers, 3.0, "the Puma's status")
            time.sleep(0.2)  # the newest of them
            with op.lock:
                m = op.controllers["puma"]
            return int(m["rejected_stale"] + m["rejected_foreign"])
        finally:
            op.close()


def _flood(endpoint: str, users: Path, seconds: float, hz: float) -> int:
    """With servo_comm's login, servo_comm's own newest Puma set-point again and again (each
    stale) at `hz` for `seconds`; how many were sent."""
    key = keys.key("default", keys.CTRL_SETPOINT, "puma")
    with session.open_session(suite.tool_config(endpoint, users, "recorder")) as rec:
        sub = rec.declare_subscriber(key, zenoh.handlers.RingChannel(1))  # servo_comm's
        payload = sub.recv().payload.to_bytes()  # own may not read its set-points
    with session.open_session(suite.tool_config(endpoint, users, "servo_comm")) as zs:
        return suite.flood_puts(zs.declare_publisher(key), payload, hz, seconds)


def test_no_login_can_hold_the_loop_by_not_reading_or_flood_it(tmp_path: Path) -> None:
    """A session logged in as `monitor` (the listen-only role), opened as a third-party tool
    would be, subscribes to everything a monitor may read and never reads it for 20 s: the
    router sends to it as DROP (it is not on the loop's unix socket), so the loop never waits
    for it: the system stays RUNNING, and the Puma's set-points keep coming one per period.
    Then, with servo_comm's login, a flood of 10x the set-point rate of stale set-points on
    ctrl/puma/setpoint: the router lets through at most its ceiling per network writer
    (protocol/rate_limits.py), the controller refuses those, and the system stays RUNNING."""
    run = tmp_path / "run"
    users = tmp_path / "users"
    with running_hold(run, "--secure", "--users", str(users)) as launched:
        with session.open_session(suite.tool_config(launched.endpoint, users, "monitor")) as zs:
            stalled = [zs.declare_subscriber(k, zenoh.handlers.FifoChannel(1))
                       for k in keys.subscriptions("default", "monitor")]
            t0 = time.monotonic_ns()
            time.sleep(STALL_S)  # never read
            t1 = time.monotonic_ns()
            assert ctl(run, "status")["mode"] == "RUNNING"
            for sub in stalled:
                sub.undeclare()
        rate = 1.0 / (EVERY * DT)  # the set-points' own rate
        before = _puma_refused(run)
        sent = _flood(launched.endpoint, users, FLOOD_S, 10 * rate)
        time.sleep(0.5)
        refused = _puma_refused(run) - before
        assert ctl(run, "status")["mode"] == "RUNNING"
    assert launched.summary["safe_holds"] == []
    ceiling = rate_limits.CEILING * rate * FLOOD_S
    assert sent >= 5 * rate * FLOOD_S, sent  # a flood it was (at least 5x)
    assert 0 < refused <= 1.1 * ceiling, (sent, refused, ceiling)
    states = sorted((m for topic, _, m in reader.messages(run / "recording.mcap")
                     if topic.endswith("/ctrl/puma/state") and reader.has_header(m)
                     and t0 <= m["t_ns"] <= t1), key=lambda m: m["tick"])
    period = round(0.004 / DT)
    assert len(states) >= 0.9 * STALL_S / (period * DT), len(states)
    # the ticks between the states where the applied set-point changed: one set-point each
    # period; the most it waited for one
    changed = [m["tick"] for a, m in itertools.pairwise(states)
               if m["setpoint_seq"] != a["setpoint_seq"]]
    longest = max(b - a for a, b in itertools.pairwise(changed))
    assert longest <= 2 * period, f"a set-point gap of {longest} ticks"
