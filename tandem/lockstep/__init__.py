"""The lockstep simulation: the whole stack stepped in one process on the sim clock, one primitive
(`simulation`), the task loop's lockstep cell (`cell`) and the task's trials (`trials`)."""
