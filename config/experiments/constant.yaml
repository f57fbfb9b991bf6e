# Regulation to a constant set-point (the control problem of the paper, section 4.2): from the
# image centre, where the robot starts, to X_i* = (76, 54) px, held for the whole run.
# Applies over config/rig.yaml, controller.yaml and reference.yaml, for the nodes
# (--params-file ... --params-file config/experiments/constant.yaml) and for
# `pprobot experiment --config config/experiments/constant.yaml`.
/**/reference:
  ros__parameters:
    kind: constant               # [-]
    centre_px: [76.0, 54.0]      # [px] the set-point (column, row)
/**/experiment:
  ros__parameters:
    duration_s: 10.0             # [s]
    warmup_s: 0.0                # [s] the only segment starts at 0 s: score it (its last 0.5 s)
    seed: 0                      # [-]
    vision_noise_px: 0.02        # [px] the tracker's measured RMS error on the rig's images
