"""Per-robot trajectory following (the point-offset follower and every stop) and the primitive sequencer."""
