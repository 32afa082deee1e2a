"""ROS 2 adapters over the core: the nodes and their helpers (the only package that imports rclpy)."""
