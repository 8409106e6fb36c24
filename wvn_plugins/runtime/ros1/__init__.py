"""The live runtime behind a ROS 1 node (docs/ros.md): `wvn ros1 CONFIG --params TOPICS.yaml --out OUT`.

`messages` is the one module that converts ROS messages to the runtime's types and back;
`node` subscribes, feeds a `QueueSource`, runs `LiveRun` and publishes what it predicts.
Nothing else in the package imports this package: it needs rospy, which comes from
Debian's ROS 1 packages (`make ros1`), not from pip.
"""
