"""Thin rclpy nodes around ehra_ros.core (one node class per file)."""
