"""The flight recorder: every trial as a ROS 2 bag in MCAP storage (docs/recorder.md)."""
