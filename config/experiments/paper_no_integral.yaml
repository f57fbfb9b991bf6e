# The paper's experiment without integral action (Fig. 12-13, left): K_I = diag(0, 0).
/**/controller:
  ros__parameters:
    gains:
      ki: [0.0, 0.0]             # [N/(px s)] paper, Fig. 12 left
/**/experiment:
  ros__parameters:
    duration_s: 20.0             # [s]
    warmup_s: 5.0                # [s]
    seed: 0                      # [-]
    vision_noise_px: 0.02        # [px]
