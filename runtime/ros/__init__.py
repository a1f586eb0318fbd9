"""ROS 2 bags (MCAP, sqlite3) in and out, torch-free (`pip install sparc-deploy[ros]`: rosbags).

`sparc.runtime.ros` is the folder runtime/ros/ (setup.py maps the folders under one import root).
msgs.py: the type store (with vision_msgs registered) and message helpers; convert.py: `sparc-convert`,
a nuScenes-format recording to a bag; bagout.py: the detections bag `sparc-run --bag-out` writes. The
bag reader is the recording source runtime/sources/rosbag.py.
"""
