"""Serial boards: line protocol, pyserial drivers, device-time mapping and pty emulators (no ROS)."""
