"""Every type that crosses a process or lands in a log, the codec, the scenario and the Zenoh key layout;
imports nothing else of Tandem."""
