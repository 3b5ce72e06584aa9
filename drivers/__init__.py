"""Hardware edges (serial bases, tracker sources). The Create 2 driver arrives with the runtime issue (#5)."""
