"""A user's nodes for the ehra_ros rig (README.md): only rclpy and the standard message packages."""
