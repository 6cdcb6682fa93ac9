"""Nodes of the bringup package: the rosbag2 recorder, the load profile, the per-sample stream."""
