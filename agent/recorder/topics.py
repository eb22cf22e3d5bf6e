"""Every topic the recorder writes and its message type (docs/recorder.md says what each holds)."""

TOPICS: dict[str, str] = {
    "/camera/color/image_raw": "sensor_msgs/msg/Image",
    "/camera/aligned_depth_to_color/image_raw": "sensor_msgs/msg/Image",
    "/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
    "/t265/odom": "nav_msgs/msg/Odometry",
    "/t265/confidence": "std_msgs/msg/UInt8",
    "/odom/wheel": "nav_msgs/msg/Odometry",
    "/odom/fused": "nav_msgs/msg/Odometry",
    "/arm/joint_states": "sensor_msgs/msg/JointState",
    "/arm/command": "owmm_msgs/msg/ArmCommand",
    "/base/cmd_vel": "geometry_msgs/msg/TwistStamped",
    "/can/frames": "owmm_msgs/msg/CanFrame",
    "/owmm/events": "owmm_msgs/msg/Event",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}
