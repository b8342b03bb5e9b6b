"""The three supervisor boards of the report's machine room (sec. 6), each a process.

- `servo_comm`: the only one that commands the controllers: gathers their states into the
  15-joint system state, forwards the kinematics' set-points (checked: the last line of
  defence), supervises controllers and boards, safe hold, reset, emergency stop.
- `force_acq`: fingertip and palm sensors -> tared, filtered, base-frame forces, faults.
- `kinematics`: the solver (handarm.kinematics) at a fixed rate, integrating set-points.

Each is a few read -> update -> write loops (`board.serve`) around pure objects that the
unit tests call directly.
"""
