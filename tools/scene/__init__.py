"""The fleet in Foxglove: a 3D scene drawn from what the fleet publishes (draw.py, pure) and
``fleet foxglove``, a live bridge serving every fleet key and the scene over the Foxglove
WebSocket protocol (bridge.py)."""
