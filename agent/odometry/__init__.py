"""Odometry: pose sources (T265 visual odometry, simulation, replay), the fusion filter, return to start.

For resets the loop uses `resetter.OdometryResetter` (the loop's `Resetter`) over `reset.ReturnToStart`,
which drives from the `fused.FusedOdometry` estimate (the `fusion.OdometryFilter` EKF).
"""
