"""The `airdamper` command: ROS-style verbs that work where only the rclpy wheels exist."""
