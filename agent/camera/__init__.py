"""The camera family: the `Camera` interface, the shared streaming base with its stall watchdog, and
the backends (RealSense D435 in `agent.camera.realsense`, replay in `agent.camera.replay`)."""
