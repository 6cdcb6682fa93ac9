"""Composing nodes into a rig and running it (the launch file of a project without ros2 launch)."""
