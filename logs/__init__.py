"""MCAP recording, replay and Rerun export. Arrives with the logging issue (#6)."""
