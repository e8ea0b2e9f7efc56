"""A ROS 2 robot in the world's place.

    codec.py      rmw_zenoh / zenoh-bridge-ros2dds keys, attachments, DDS names and QoS, Cyclone
                  configs, CDR messages, frames (pure)
    dds_types.py  the messages as DDS types (final, XCDR1), as ROS 2's middlewares declare them (pure)
    dds.py        the robot's side over DDS (Cyclone DDS): a participant with the bridge's ros_bus interface
    bridge.py     the bridge process (`distrecon bridge ros2`)
    fake.py       a stand-in ROS 2 robot on Zenoh or DDS (`distrecon fake-ros2-robot`), for tests and dry runs
    roundtrip.py  the bridge-robot round trip on each style (`distrecon bench ros2`)
"""
