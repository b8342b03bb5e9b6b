"""The start-up timeout: a required board that never starts puts the system in safe hold,
named, once `supervisor.servo_comm.startup_timeout_s` has passed (real processes, a real
router; the kinematics board is simply never started)."""

from __future__ import annotations

import time
from pathlib import Path

from handarm.deploy.ops.operator import Operator
from handarm.deploy.system.launch import System
from handarm.protocol import session

TIMEOUT_S = 4.0


def test_a_board_that_never_starts_is_a_named_fault(tmp_path: Path) -> None:
    system = System(["--set", f"supervisor.servo_comm.startup_timeout_s={TIMEOUT_S}"],
                    tmp_path, record=False)
    try:
        system.start("default", roles=("emulator", "servo_comm", "force_acq"))
        with session.open_session(system.session_config()) as zs:
            op = Operator(zs, "default")
            try:
                op.wait(lambda o: {"emulator", "servo_comm", "force_acq"} <= o.alive, 90.0,
                        "the processes up", system.check)
                up = time.monotonic()
                op.wait(lambda o: o.mode() == "STARTING", 10.0, "STARTING", system.check)
                op.wait(lambda o: o.mode() == "SAFE_HOLD", TIMEOUT_S + 10.0, "the timeout",
                        system.check)
                held = time.monotonic()
                assert op.status is not None
                assert op.status["fault"] == \
                    f"board kinematics never started (start-up timeout {TIMEOUT_S:g} s)"
                # servo_comm's clock starts at its first supervision: before the others are up
                assert held - up <= TIMEOUT_S + 1.0
                op.wait(lambda o: len(o.controllers) == 3 and all(
                    c["mode"] == "SAFE_HOLD" for c in o.controllers.values()), 5.0,
                    "every controller holding", system.check)
            finally:
                op.close()
    finally:
        codes = system.stop()
    assert all(code == 0 for code in codes.values()), codes
