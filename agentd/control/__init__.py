"""agentd.control: the agent's control laws as pure functions (no I/O).

backstepping.py: altitude and attitude backstepping, position-to-attitude mapping, gains;
consensus.py: the consensus/formation laws; reference.py: reference trajectories r(t).
"""
