"""rclpy adapters (the only modules of this package that import rclpy)."""
