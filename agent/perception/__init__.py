"""Perception for the grasp: door and handle segmentation, plane and handle geometry, calibration files."""
