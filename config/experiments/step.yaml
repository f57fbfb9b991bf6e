# A single step of the set-point (the step response of the visual PID): X_i* holds the image
# centre while the integral charges against the constant load, then steps by 16 px in x and y.
# Applies over config/rig.yaml, controller.yaml and reference.yaml, for the nodes
# (--params-file ... --params-file config/experiments/step.yaml) and for
# `pprobot experiment --config config/experiments/step.yaml`.
/**/reference:
  ros__parameters:
    kind: step                   # [-]
    centre_px: [64.0, 64.0]      # [px] before the step
    amplitude_px: [16.0, 16.0]   # [px] size of the step per axis: (80, 80) px after it
    step_time_s: 6.0             # [s] after the warm-up, so the step's segment is scored
/**/experiment:
  ros__parameters:
    duration_s: 16.0             # [s] 10 s after the step
    warmup_s: 5.0                # [s] the integral needs about 5 s to charge
    seed: 0                      # [-]
    vision_noise_px: 0.02        # [px] the tracker's measured RMS error on the rig's images
