"""The ROS-free replica of the tube loop and the studies run on it (identification, tuning)."""
