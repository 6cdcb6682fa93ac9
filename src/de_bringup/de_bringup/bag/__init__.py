"""rosbag2 files: writing, reading, recovering, replaying, field units."""
