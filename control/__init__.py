"""control: the control laws as pure functions over plain floats (no I/O, no numpy).

vehicle.py: the vehicle parameters of the paper's model (its table, eq. 3);
backstepping.py: altitude and attitude backstepping (eq. 5-13), position to attitude
(eq. 14-16), the gains; consensus.py: the consensus and formation laws (eq. 20-38);
reference.py: the leader's reference trajectories r(t); failsafe.py: the vehicle's own
level-and-descend controller that simd flies when an agent falls silent.

Used by the agents (agentd), by simd (the failsafe) and by scenarios (validation).
"""
