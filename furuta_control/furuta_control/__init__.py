"""Theta filter and controller nodes; shared rclpy helpers of the stack."""
