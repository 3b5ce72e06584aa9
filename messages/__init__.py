"""Every type that crosses a process or lands in a log; imports nothing else of Tandem."""
