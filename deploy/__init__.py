"""Everything around the running system, one folder per job:

- `system/`: run it: `handarm launch` (launch.py, processes.py, launch_scenarios.py), the
  router (router.py), hosts in network namespaces (netns.py), `handarm demo` (demo.py);
- `record/`: `handarm record` (recorder.py), reading a recording (reader.py), `handarm
  report` (report.py) and the per-hop latency of a control cycle (hops.py);
- `ops/`: steer a running system: the operator client (operator.py), `handarm ctl` (ctl.py);
- `faults/`: fault injection: the `handarm faults` suite (suite.py) and its judge (judge.py),
  `handarm inject` (inject.py) on the `Injector` library (injector.py), and the host-stall
  probes `handarm stalls` (stalls.py);
- `bench/`: `handarm bench NAME` (latency.py, observer.py, emulator.py, solver_step.py with
  its Pinocchio peer, pinocchio_peer.py) and `handarm relay`, the latency floor (relay.py).
"""
