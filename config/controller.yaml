# Visual PID controller (eq. 44): ros2 run pprobot_control controller_node --ros-args
#   --params-file config/rig.yaml --params-file config/controller.yaml
# The controller also reads geometry.link_length_m and camera.rotation_rad from rig.yaml.
/**/controller:
  ros__parameters:
    gains:
      kp: [0.22, 0.22]           # [N/px] paper, section 5
      ki: [0.176, 0.156]         # [N/(px s)] paper, section 5
      kd: [0.004, 0.004]         # [N s/m] paper, section 5
    saturation:
      function: tanh             # [-] f(Y) = eps tanh(Y/eps), in F(tanh 1, eps)
      epsilon_px: 1.0            # [px] assumed
    limits:
      integral_clamp_px_s: 0.0   # [px s] 0 = no clamp (the paper has none)
      torque_limit_nm: 2.5       # [N m] assumed: the drive's joint-side limit
      min_jacobian_conditioning: 0.05    # [-] fault below this sigma_min/sigma_max of S
    velocity:
      filter_cutoff_hz: 0.0      # [Hz] 0 = plain backward difference (the paper)
    # node parameters (defaults in pprobot_control.controller_node.NODE_DEFAULTS)
    vision_timeout_frames: 3     # [frames] no new vision for 3 vision periods -> damping, integral frozen
    joint_state_timeout_s: 0.01  # [s] incremental encoders older than this -> fault, zero torque
    absolute_timeout_s: 0.05     # [s] absolute encoders older than this -> fault, zero torque
    # [-] SCHED_FIFO priority of the 2 kHz loop (as the plant's; refused with a warning without
    # CAP_SYS_NICE): measured 1998.7 Hz with it against 1938 Hz without, the graph on 2 cores
    realtime_priority: 50
