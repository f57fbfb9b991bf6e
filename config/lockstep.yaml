# Lockstep simulated time for the whole graph (scripts/run_graph.sh --lockstep passes it last).
# The plant owns simulated time: it publishes /clock and steps a tick only when the torque
# computed from that tick's samples (and the tracker's pixel due at it) has arrived; every node
# runs on simulated time. Results then do not depend on how the host schedules the processes:
# the graph computes what `pprobot experiment --vision rendered` computes. Use real time (the
# default, without this file) for timing studies.
/**:
  ros__parameters:
    lockstep: true               # [-] every node: lockstep mode (plant, controller, tracker, reference)
    use_sim_time: true           # [-] every node's ROS clock follows /clock
