"""The trial runtime: simulating a study's trials in any number of processes on any number of hosts — the
exploration's batches, the served waiting trials of the later stages, the verifier, the worker loop and the
liveness of the processes (heartbeats, presence, dead workers)."""
