"""rosbag2 bags through the pure-Python ``rosbags`` library: crash-safe writing, inspection, play schedules
and offline replay of the transmissibility estimator. No rclpy here (the recorder node and the play verb
wire these to ROS)."""
