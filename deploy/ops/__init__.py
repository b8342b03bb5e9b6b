"""Steering a running system: the operator client and `handarm ctl`."""
