"""The papers' numbers and figures from a bag (no rclpy here)."""
