"""Tracker frames to body estimates. Arrives with the control-stack issue (#3)."""
