"""The task: the one task loop over a cell (`loop`), the planned path and envelopes it runs on (`model`), and the
nominal plan (a dry run of the loop)."""
