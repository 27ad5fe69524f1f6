"""scenarios: the fleet's configuration as data.

scenario.py: scenario files (TOML: fleet size and spawn, rates, gain overrides, timed events)
and their timeline of versioned configuration messages; book.py: the configuration book,
which holds every configuration message an agent (or a tool) knows and says which one is in
force at a sim time. Shipped scenarios: ``paper.toml``, ``ring.toml``. Imports neither
daemon; simd reads a scenario for its fleet size and spawn (``simd --scenario``).
"""
