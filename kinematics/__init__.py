"""Pure math of the report, shared by the simulator, the emulated hardware and the supervisor.

No I/O here: robot models as data (`models`), the solver step (`solver`), the null-space
projectors (`projectors`), the alpha gains (`gains`), the force loop (`force`), time laws
(`trajectory`) and the contact model (`contact`).
"""
