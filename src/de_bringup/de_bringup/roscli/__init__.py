"""
``de_topic``, ``de_param``, ``de_node``: a ROS user's command-line tools (ros2 topic, ros2 param,
ros2 node) on rclpy alone, one module per command family and ``common`` for what they share.
"""
