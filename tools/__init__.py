"""tools: the ``fleet`` CLI (launcher, control commands, router, bench) and the in-process
fleet used by tests and benchmarks."""
