# Reference (set-point) generator: ros2 run pprobot_control reference_node --ros-args
#   --params-file config/reference.yaml
# The paper's reference: x_i* square wave of 16 px amplitude at 0.2 Hz, y_i* at 0.4 Hz.
/**/reference:
  ros__parameters:
    kind: square                 # [-] square | step | constant
    centre_px: [64.0, 64.0]      # [px] (column, row) about which the reference moves
    amplitude_px: [16.0, 16.0]   # [px] paper: 16 px square waves
    frequency_hz: [0.2, 0.4]     # [Hz] paper: x at 0.2 Hz, y at 0.4 Hz
    step_time_s: 1.0             # [s] kind=step: time of the step from centre to centre + amplitude
    # [-] true: the reference's time origin is the first motor_torques it receives, so the
    # set-points and the closed loop start together as in the offline experiment (both at t = 0)
    # whatever the start-up order; until then the value at t = 0 is held.  false: the node's start
    start_on_first_command: true
