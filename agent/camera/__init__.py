"""The camera family: the `Camera` interface, `StreamingCamera` (streaming.py) with its stall watchdog,
and the backends (RealSense D435, replay of a recording); `agent.hardware` picks one by config."""
