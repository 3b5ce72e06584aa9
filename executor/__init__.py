"""Per-robot trajectory following and the primitive sequencer. Arrives with the control-stack issue (#3)."""
