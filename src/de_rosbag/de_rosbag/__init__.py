"""rosbag2 bags of the DEA stack: typestore, QoS, writer, opening, reading, replay, recovery."""
