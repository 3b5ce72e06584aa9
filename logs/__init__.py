"""MCAP recording, damage-proof reading and recovery, replay (re-publication and bit-exact re-execution), and the
Rerun export."""
