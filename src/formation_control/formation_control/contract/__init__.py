"""rclpy-free contract of a formation run: what the nodes, tools, launch file and docs share."""
