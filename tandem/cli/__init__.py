"""The `tandem` command line: the parser (`main`), shared options (`options`), one module per command
(`commands/`) and the terminal output of long work (progress bars, the run's status line, plots)."""
