"""The emulated hardware: three Unimation controllers (PD plants), force sensors, the world.

controller.py: one controller's state machine, set-points, interpolation, watchdog (pure);
plant.py: the joints' dynamics and PD laws (pure); world.py: contact with a plane and a held
object; sensors.py: fingertip and palm force sensors; hardware.py: all of it as one
tick-driven object; process.py: the hardware on the bus (`handarm emulator`); lockstep.py:
the client that drives `handarm emulator --clock lockstep` over the protocol alone.
"""
