"""ROS-free core of pprobot: kinematics, dynamics, camera, visual PID law, stability check, offline experiment and metrics of a redundant planar 3-RRR parallel robot."""
