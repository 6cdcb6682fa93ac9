"""de_models: the physics of both papers, each equation once, without ROS (see package.xml)."""
