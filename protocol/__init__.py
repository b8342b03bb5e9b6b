"""Keys, messages, codec, validation and Zenoh session setup (no robot logic).

Not built yet: it comes with the wire-protocol and emulated-hardware issue.
"""
