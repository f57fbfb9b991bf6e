# Visual PID controller (eq. 44): ros2 run pprobot_control controller_node --ros-args
#   --params-file config/rig.yaml --params-file config/controller.yaml
# Belief vs truth: the controller reads the rig values it uses (geometry.base_side_m,
# link_length_m, working_mode; camera.scale_px_per_m, optical_axis_m, image_centre_px,
# rotation_rad) from rig.yaml's /** section, which the plant simulates: by default it believes the
# rig. The same names set in this section override /** for the controller alone (rcl ranks a
# node's own section above /**): a calibration error, e.g.  camera: {rotation_rad: 0.05}.
# visual_pid uses only L (or belief.proximal_length_offset_m) and beta; joint_pid all of them.
/**/controller:
  ros__parameters:
    law: visual_pid              # [-] visual_pid (eq. 44, the paper) or joint_pid (PID on the active joints)
    gains:
      kp: [0.22, 0.22]           # [N/px] paper, section 5
      ki: [0.176, 0.156]         # [N/(px s)] paper, section 5
      kd: [0.004, 0.004]         # [N s/m] paper, section 5
    # joint_pid: tau_i = kp e_i + ki integral(e_i) - kd qdot_i, e = theta* - theta, theta* from the
    # desired pixel through the believed camera and IK. Assumed, chosen on the paper's rig with an
    # exact belief from a 6 x 5 x 3 grid (kp 0.5-5, ki 0-6, kd 0-0.03) of 20 s paper runs: the
    # point whose settling (0.20 s) and overshoot (2.1 px) match the visual PID's (0.25 s, 2.7 px)
    # with the smallest steady-state error (0.63 px against 0.51) below 2/3 of the torque limit
    # (peak 1.6 N m against 1.2). In task space kp is a stiffness S^T kp S = 190-235 N/m at the
    # image centre (eigenvalues of S^T S 63 and 78 rad^2/m^2), the visual PID's K_P eta*h 132 N/m.
    joint_gains:
      kp: [3.0, 3.0, 3.0]        # [N m/rad] assumed (see above)
      ki: [1.5, 1.5, 1.5]        # [N m/(rad s)] assumed
      kd: [0.03, 0.03, 0.03]     # [N m s/rad] assumed (the joints' own 0.13 N m s/rad does most)
    saturation:
      function: tanh             # [-] f(Y) = eps tanh(Y/eps), in F(tanh 1, eps)
      epsilon_px: 1.0            # [px] assumed
    limits:
      integral_clamp_px_s: 0.0   # [px s] 0 = no clamp (the paper has none)
      joint_integral_clamp_rad_s: 0.0    # [rad s] joint_pid: 0 = no clamp, as the visual PID's
      torque_limit_nm: 2.5       # [N m] assumed: the drive's joint-side limit
      min_jacobian_conditioning: 0.05    # [-] fault below this sigma_min/sigma_max of S
    velocity:
      filter_cutoff_hz: 0.0      # [Hz] 0 = plain backward difference (the paper)
    # the belief's per-leg corrections (the rig has one L and one base side): zero = the rig's
    belief:
      proximal_length_offset_m: [0.0, 0.0, 0.0]   # [m] believed a_i minus geometry.link_length_m
      distal_length_offset_m: [0.0, 0.0, 0.0]     # [m] believed b_i minus geometry.link_length_m
      base_offset_m: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # [m] believed (dx, dy) of A_1, A_2, A_3
    # node parameters (defaults in pprobot_control.controller_node.NODE_DEFAULTS)
    vision_timeout_frames: 3     # [frames] no new vision for 3 vision periods -> damping, integral frozen
    joint_state_timeout_s: 0.01  # [s] incremental encoders older than this -> fault, zero torque
    absolute_timeout_s: 0.05     # [s] absolute encoders older than this -> fault, zero torque
    # [-] SCHED_FIFO priority of the 2 kHz loop (as the plant's; refused with a warning without
    # CAP_SYS_NICE): measured 1998.7 Hz with it against 1938 Hz without, the graph on 2 cores
    realtime_priority: 50
    # [-] SCHED_FIFO priority of this node's Fast DDS threads (dds.*) while the loop runs at
    # realtime_priority (at most it), 0 = normal scheduling.  Just under the loop:
    # a send or a take of the loop waits for a lock one of them holds, and at normal scheduling
    # the recorder or the tracker ran first (up to 3 ms; bench/README.md, "Middleware threads")
    middleware_priority: 45
    # [-] the CPU every thread of the node runs on while its loop runs in real time, -1 = any
    # (the plant's is 0: the two SCHED_FIFO loops never share a core; bench/README.md, "CPU
    # affinity")
    cpu_affinity: 1
