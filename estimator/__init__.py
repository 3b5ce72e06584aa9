"""Tracker frames to body estimates: outlier gate, staleness, unwrapped heading, fitted velocity, window sensing."""
