"""Thin rclpy nodes around ehra_ros.model (one node class per file)."""
