"""agentd: one agent. control/ holds the pure control laws, core.py the per-tick agent
logic (configs, neighbours, control step) without I/O, daemon.py its Zenoh loop."""
