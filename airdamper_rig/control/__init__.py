"""Pure control: PID, low-pass filters, rate limiter (no ROS)."""
