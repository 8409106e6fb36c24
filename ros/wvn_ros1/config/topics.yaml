# The topics file of `wvn convert` (docs/recordings.md), here for a robot with one front camera.
odometry: /odom                  # nav_msgs/Odometry: base pose and body-frame twist
command: /cmd_vel                # geometry_msgs/Twist or TwistStamped: the operator's command
command_timeout: 0.5             # s after which a command no longer holds (then 0)
robot: {footprint_width: 0.4, footprint_length: 0.8}
cameras:
  front:
    image: /front/image          # sensor_msgs/Image or CompressedImage
    camera_info: /front/camera_info
    # T_base_camera: [x, y, z, qx, qy, qz, qw]   # optical frame in the base frame; without it: /tf_static
