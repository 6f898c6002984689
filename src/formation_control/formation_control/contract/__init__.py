"""What every layer above the core agrees on, as plain data (no rclpy).

:mod:`.topics` (topic names, message types, QoS, publishers and readers,
``expected_subscribers``), :mod:`.schedule` (the announced run
:class:`~.schedule.Schedule`), :mod:`.timing` (step <-> stamp).  Used by the nodes,
the bag package, the tools, the launch file and the docs.  Import the
submodules (nothing is imported here, so a reader of the topic table does not
load the scenario loader).
"""
