"""Data sets larger than one process: sharded, resumable, on a process pool or Ray (issue 16)."""
