"""The simulated rig loop: plant + sensor models + board emulators + real-time pacing (no rclpy)."""
