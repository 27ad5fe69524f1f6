"""simd: the sim daemon. model.py is the paper's vehicle model (eq. 3) and its RK4 kernel,
physics.py the fleet of vehicles with held inputs, ground and failsafe (pure), daemon.py
the Zenoh loop around them (realtime or lockstep clock)."""
