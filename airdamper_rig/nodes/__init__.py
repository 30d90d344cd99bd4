"""Thin rclpy nodes, one module per executable; they wire ROS to the pure layers and hold no physics."""
