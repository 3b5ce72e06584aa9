"""The simulated backend: the quasi-static mechanics (`mechanics/`), the simulated world and tracker, and a
Create 2 emulated byte for byte on a pseudo-terminal."""
