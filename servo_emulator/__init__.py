"""The emulated hardware: three Unimation controllers (PD plants), force sensors, the world.

Not built yet: it comes with the wire-protocol and emulated-hardware issue.
"""
