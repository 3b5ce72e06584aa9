"""ROS 2 on Zenoh without a ROS install: the messages (CDR through `rosbags`) and the two Zenoh dialects.

`messages.py` turns the few ROS 2 messages Tandem speaks (Twist, TwistStamped, Odometry, PoseStamped, TFMessage)
into CDR bytes and back with `rosbags`' typestore; `rmw_zenoh.py` is rmw_zenoh's wire (key expressions with
the REP-2011 type hash, the 33-byte attachment, liveliness tokens); `bridge.py` is zenoh-bridge-ros2dds's
(the topic's name as the key). Pure: no session here; the drivers that talk hold theirs.
"""
