# Lockstep simulated time for the whole graph (scripts/run_graph.sh --lockstep passes it after
# the other files). The plant owns simulated time: it publishes /clock and steps a tick only when
# the torque computed from that tick's samples (and the tracker's pixel due at it) has arrived;
# every node runs on simulated time. Results then do not depend on how the host schedules the
# processes: the graph computes what `pprobot experiment --vision rendered` computes. Use real
# time (the default, without this file) for timing studies.
#
# One section per node, not /**: rcl gives a node's own section precedence over /** whatever the
# file order, so `lockstep: false` in config/plant.yaml would win over a /** here.
/**:
  ros__parameters:
    use_sim_time: true           # [-] every node's ROS clock follows /clock
/**/plant:
  ros__parameters:
    lockstep: true               # [-] publish /clock, step a tick once its torque (and pixel) arrived
/**/controller:
  ros__parameters:
    lockstep: true               # [-] compute each tick once its inputs arrived, answer every tick
/**/tracker:
  ros__parameters:
    lockstep: true               # [-] answer every frame (a lost one with NaN), reliable streams
/**/reference:
  ros__parameters:
    lockstep: true               # [-] set-points one segment ahead, stamped in simulated time
