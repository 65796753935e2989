"""Recording and replaying dsip-ros traffic as rosbag2-compatible MCAP bags.

Pure core (no rclpy): ``writer`` (BagWriter), ``reader`` (BagReader), ``schemas`` (ros2msg
definitions and type hashes from the installed ``share/<pkg>/msg`` files), ``qos_yaml``
(rosbag2's ``offered_qos_profiles``), ``recovery`` (rebuild a SIGKILLed bag) and ``player``
(playback timing). Thin nodes: ``recorder_node`` (``dsip-recorder``) and ``player_node``.
"""
