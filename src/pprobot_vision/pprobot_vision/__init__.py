"""Marker tracker of the pprobot rig: ROS-free OpenCV sub-pixel tracker and its node."""
