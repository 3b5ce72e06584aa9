"""The processes of a cell on the bus: the coordinator (the task loop over the bus), the robot daemon, the
simulated cell, and what they share (loop timing, real-time scheduling, dying with the run that started them)."""
