"""A ROS 2 robot in the world's place.

    codec.py    rmw_zenoh / zenoh-bridge-ros2dds keys, attachments, CDR messages, frames (pure)
    bridge.py   the bridge process (`distrecon bridge ros2`)
    fake.py     a stand-in ROS 2 robot on Zenoh (`distrecon fake-ros2-robot`), for tests and dry runs
"""
