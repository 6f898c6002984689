"""Bag format knowledge without rclpy: the per-step topics, the CDR stamp reader, the
rosbags MCAP writer, the reader and the recovery/repair of unfinished bags."""
