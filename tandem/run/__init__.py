"""`tandem run`: the host that starts a cell's processes, watches them and stops them, on either backend, and
the run's log."""
