"""Distributed adaptive formation control of unicycle robots (ROS 2 Jazzy)."""

__version__ = "0.1.0"
