"""The report's simulations in one process (sec. 5-6): scenarios, runner, metrics, figures.

The solver (kinematics/) is closed on an ideal manipulator, as in the report; the bus version
of the same scenarios runs through the supervisor and the emulated hardware.
"""
