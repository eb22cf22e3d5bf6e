"""Odometry: pose sources (T265 visual odometry, simulation, replay), the fusion filter, return to start.

- `ekf`: `OdometryFilter`, the EKF that fuses wheel odometry and visual odometry (the `[odometry.fusion]`
  table is its `FusionConfig`);
- `fused_odometry`: `FusedOdometry`, which reads the base and the `PoseSource` and feeds the filter;
- `return_to_start`: `ReturnToStart`, which drives the base to a goal pose from that estimate, and the
  trial gate (the `[odometry.reset]` table is its `ResetConfig`);
- `resetter`: `OdometryResetter`, the loop's `Resetter` over `ReturnToStart`.
"""
