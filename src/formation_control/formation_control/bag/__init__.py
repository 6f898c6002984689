"""Bag format knowledge of a formation run, without rclpy.

:mod:`.topics` (the topics a bag holds, offered QoS records), :mod:`.cdr`
(stamps and strings read from serialized messages), :mod:`.writer` (the
rosbags MCAP writer the recorder node uses), :mod:`.reader` (a recorded run
into numpy arrays).  The nodes and the tools both import it.
"""
