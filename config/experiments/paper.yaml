# The paper's experiment (Fig. 12-13, right): K_P, K_I, K_D of section 5, 16 px square waves.
# Applies over config/rig.yaml, controller.yaml and reference.yaml (which already hold the paper's
# values), for the nodes (--params-file ... --params-file config/experiments/paper.yaml) and for
# `pprobot experiment --config config/experiments/paper.yaml`.
/**/experiment:
  ros__parameters:
    duration_s: 20.0             # [s]
    warmup_s: 5.0                # [s] the integral needs about 5 s to charge
    seed: 0                      # [-]
    vision_noise_px: 0.02        # [px] the tracker's measured RMS error on the rig's images
