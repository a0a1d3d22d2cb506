"""Live: routing per vehicle (``monitor``), the run loop (``run``), status snapshots and sinks."""
