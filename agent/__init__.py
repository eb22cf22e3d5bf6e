"""owmm agent: the one process on the robot that senses, acts, and learns from practice."""

__version__ = "0.1.0"
