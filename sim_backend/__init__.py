"""The simulated backend: quasi-static mechanics (and, later, the simulated world and base emulators)."""
