"""Robot bridges: processes that take the world's place for real robots (the world contract,
docs/world-contract.md). `ros2/`: a ROS 2 robot over Zenoh or DDS."""
