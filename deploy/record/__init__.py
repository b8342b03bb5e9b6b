"""Recording the bus into MCAP, reading it back, and the reports made from a recording."""
