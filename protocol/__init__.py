"""Keys, messages, codec, validation and Zenoh session setup (no robot logic).

- `keys`: the one key table (`STREAMS`: key, publisher, subscribers, rate, QoS, schema);
- `schema`, `messages`: every message's fields, types, units and ranges;
- `codec`: msgpack encoding, and validating decoding of untrusted bytes (`ProtocolError`);
- `session`: zenoh configuration, sessions that always close, QoS-aware declarations;
- `spec`: generates SPEC.md (`python -m handarm.protocol.spec > protocol/SPEC.md`), the
  contract a third party writes a client from.

`session` imports zenoh and is not imported here.
"""

from .codec import DecodeStats, Encoder, Header, ProtocolError, SeqTracker, decode, encode

__all__ = ["DecodeStats", "Encoder", "Header", "ProtocolError", "SeqTracker", "decode",
           "encode"]
