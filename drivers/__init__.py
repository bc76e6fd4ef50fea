"""The CAN layer: the DBC contract, bus opening, link impairments, the lockstep handshake."""
