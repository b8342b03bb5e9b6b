"""handarm: the MIT AI Lab hand-arm redundancy report as software.

The design card's folders install under this namespace: handarm.kinematics (kinematics/),
handarm.sim (sim/), handarm.protocol, handarm.servo_emulator, handarm.supervisor and
handarm.deploy. This folder holds what they share: the command line and the configuration.
"""
