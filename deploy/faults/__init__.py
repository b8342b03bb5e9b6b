"""Fault injection against a running system: the suite, its judge, the injector, the probes.

The faults themselves are applied where they happen: message faults at the publisher
(protocol/interposer.py), sensor and controller faults in the emulated hardware
(servo_emulator/hardware_faults.py), both asked for with a FaultSpec (protocol/fault_spec.py)
over a process's fault port (protocol/fault_port.py).
"""
