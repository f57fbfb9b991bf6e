# Node parameters of the real-time plant (pprobot_sim plant_node), not of the rig: every rig value
# lives only in config/rig.yaml.  Use both:
#   ros2 run pprobot_sim plant_node --ros-args --params-file config/rig.yaml --params-file config/plant.yaml
# These are the defaults (pprobot_sim.rig_clock.PLANT_DEFAULTS); all can be changed at runtime
# (ros2 param set /pprobot/plant camera_latency_s 0.003), the rig parameters cannot.
/**/plant:
  ros__parameters:
    # [s] no valid motor_torques for longer than this -> zero torque (drive disabled) until the
    # next valid command; 40 control periods
    watchdog_timeout_s: 0.02
    # [s] exposure (the image stamp) to publication, rounded to 0.5 ms ticks.  4 ms + the image
    # hop (~0.3-0.6 ms) + the tracker (~0.1-1 ms) + the end_effector_px hop (~0.2-0.3 ms) puts the
    # measurement at the controller about timing.vision_delay_s = 5 ms after the exposure
    camera_latency_s: 0.004
    # [s] period of /diagnostics
    diagnostics_period_s: 1.0
    # [s] period of ground_truth, rounded to 0.5 ms ticks (0: every tick); its stamps fall on the
    # multiples of it from tick 0.  The camera's rate: at 2 kHz the stream took 4-8 % of the graph's CPU; at
    # 200 Hz the paper run's steady-state error moves by 0.2 %, its settling time by up to 5 ms
    # (bench/README.md, "What runs at 2 kHz: ground truth")
    ground_truth_period_s: 0.005
    # [s] lateness made up by running the missed ticks back to back (all published); after a
    # longer stall the missed ticks are stepped without publishing, so simulated time always
    # equals wall time since the start
    max_catchup_s: 0.02
    # [s] last part of the wait for each tick spent spinning instead of sleeping (0 = sleep only;
    # with the 1 ns timer slack the node sets, sleeping alone wakes ~40 us late at the median)
    busy_wait_s: 0.0
    # [s] smallest interval between two warnings about rejected motor_torques of one reason
    reject_warn_throttle_s: 5.0
    # [-] SCHED_FIFO priority of the loop thread (1-99), 0 = normal scheduling.  Needs
    # CAP_SYS_NICE (or root); refused with a warning otherwise (the node runs on).  Keeps the 2 kHz
    # loop on time when the rest of the graph loads both cores: on the project's machine under a
    # load average of ~3, node tick period p99 ~550 us with it against 2-4 ms without
    realtime_priority: 50
    # [-] SCHED_FIFO priority of this node's Fast DDS threads (dds.*) while the loop runs at
    # realtime_priority (at most it), 0 = normal scheduling.  Just under the loop:
    # a take or a send of the loop waits for a lock one of them holds, and at normal scheduling
    # the recorder or the tracker ran first (up to 3 ms; bench/README.md, "Middleware threads")
    middleware_priority: 45
    # [-] the CPU every thread of the node runs on while its loop runs in real time, -1 = any.
    # The controller's is 1: the two SCHED_FIFO loops never share a core.  Pinned so on the
    # project's 2-core machine, the controller's overruns were within 1.5x the empty loop's of
    # the same run in 7 of 9 runs against 4 of 9 unpinned (bench/README.md, "CPU affinity"); a
    # CPU the machine does not have is refused with a warning
    cpu_affinity: 0
    # [-] hold the end effector at rest until the first valid motor_torques, like a rig powered on
    # with its brakes engaged (the load torque would otherwise push it to a mechanical stop before
    # the controller starts); a later watchdog trip only zeroes the torque
    brake_until_first_command: true
    # [-] lockstep simulated time (scripts/run_graph.sh --lockstep sets it through
    # config/lockstep.yaml): publish /clock, step a tick only once the torque computed from it
    # (and at a delivery tick the tracker's pixel) has arrived; read-only while running
    lockstep: false
    # [s] lockstep: wall time without the awaited input after which the plant logs what it waits
    # for (also in /diagnostics) and applies lockstep_on_timeout
    lockstep_timeout_s: 5.0
    # [-] lockstep: zero_torque (step with zero torque, as the watchdog would, at wall-clock pace
    # until the peer answers again) or stop (end the run, exit code 1)
    lockstep_on_timeout: zero_torque
    # [s] lockstep: publish the tick's samples again after this much wall time without an answer
    # (a peer matched late, a sample lost)
    lockstep_resend_s: 1.0
    # [-] lockstep: subscribers joint_states must have before tick 0 (the controller; 2 when a
    # recorder must see tick 0: run_graph.sh --record sets it)
    lockstep_start_subscribers: 1
    # [s] end the run after this much simulated time (exit code 0, real-time factor logged);
    # 0 = until stopped.  run_graph.sh --lockstep --duration S sets it
    stop_after_s: 0.0
