"""Odometry: pose sources (T265 visual odometry, simulation, replay), the fusion filter, return to start."""
