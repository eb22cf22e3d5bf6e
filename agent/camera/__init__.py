"""The camera family: the `Camera` interface and its backends (RealSense D435, replay)."""
