# The rig: every physical parameter of the simulated laboratory prototype, once.
# ROS 2 parameter file of the plant node (ros2 run pprobot_sim plant_node --ros-args --params-file
# config/rig.yaml); the offline model (pprobot_model.Rig) reads the same file. The section is /**
# so other nodes read the few rig values they need (the controller: L and beta) from here too.
# Each value: [unit] and provenance: "paper" (the chapter in shared/seed), "datasheet",
# or "assumed" (the paper gives no masses, inertias or friction; this set reproduces Fig. 12-13
# with the paper's gains, see shared/docs/ARCHITECTURE.md §5).
/**:
  ros__parameters:
    geometry:
      base_side_m: 0.40          # [m] assumed (paper: a_i + b_i < d; Fig. 3 proportions)
      link_length_m: 0.15        # [m] paper, section 5: L = 15 cm
      working_mode: [1, 1, 1]    # [-] sign of the +- of eq. 8 per leg; (1,1,1) gives alpha_i < 0, symmetric
    links:
      proximal_mass_kg: 0.15     # [kg] assumed
      proximal_com_m: 0.075      # [m] assumed: uniform rod, r = L/2
      proximal_inertia_kgm2: 2.8125e-4   # [kg m^2] assumed: uniform rod, m L^2 / 12
      distal_mass_kg: 0.10       # [kg] assumed
      distal_com_m: 0.075        # [m] assumed: uniform rod, r = L/2
      distal_inertia_kgm2: 1.875e-4      # [kg m^2] assumed: uniform rod, m L^2 / 12
      end_effector_mass_kg: 0.02 # [kg] assumed: pin and marker
    drive:
      rotor_inertia_kgm2: 1.5e-5 # [kg m^2] assumed, order of the Moog C34L80W40 datasheet class
      gear_ratio: 3.6            # [-] paper, section 5: timing belts 3.6:1
      torque_limit_nm: 2.5       # [N m] assumed: joint-side peak of the drive (motor peak x 3.6)
    friction:
      active_viscous_nms: 0.13   # [N m s/rad] assumed: motor friction and back-EMF, reflected
      passive_viscous_nms: 2.0e-4      # [N m s/rad] assumed
      active_coulomb_nm: 0.01    # [N m] assumed
      coulomb_smoothing_rad_s: 0.01    # [rad/s] assumed: tanh smoothing of the Coulomb term
    load:
      # [N m] assumed: the constant N_bar that makes K_I matter. Not docs/ARCHITECTURE.md's assumed (0.06, -0.04, 0.03):
      # with that vector N = S^T N_bar changes by 0.25 N between the corners (80,48) and (48,80) px,
      # more than the integral (decay rate K_I/K_P = 0.8 1/s) removes in a 1.25 s segment (1.2 px
      # left); this one changes by 0.11 N and still gives 3.2 px of error without K_I.
      active_torque_nm: [0.05, 0.02, -0.05]
    camera:
      scale_px_per_m: 600.0      # [px/m] assumed: eta*h of eq. 30, 128 px over about 0.21 m
      optical_axis_m: [0.0, 0.02]      # [m] assumed: O of eq. 30
      image_centre_px: [64.0, 64.0]    # [px] datasheet: centre of the 128x128 Dalsa CA-D1-0128A
      rotation_rad: 0.0          # [rad] paper, Fig. 11: image frame parallel to the robot frame
      width_px: 128              # [px] datasheet: Dalsa CA-D1-0128A
      height_px: 128             # [px] datasheet
      marker_radius_px: 2.5      # [px] assumed: bright disc on the end effector
      marker_level: 230.0        # [grey level] assumed
      background_level: 20.0     # [grey level] assumed
      noise_std: 1.0             # [grey level] assumed: sensor noise
      blur_sigma_px: 0.5         # [px] assumed: optics
      seed: 1                    # [-] pixel noise seed
    encoders:
      incremental_counts_per_rev: 7200   # [-] paper + assumed: 500-line quadrature on the motor, 3.6:1
      absolute_counts_per_rev: 4096      # [-] paper: US Digital A2, 4096 per turn
    timing:
      control_period_s: 0.0005   # [s] paper: T_ie = 0.5 ms master clock
      vision_period_s: 0.005     # [s] paper: T_im = 5 ms
      vision_delay_s: 0.005      # [s] paper: the measurement is T_im late
      absolute_period_s: 0.015   # [s] paper: T_ab = 15 ms
      substeps_per_tick: 1       # [-] assumed: one RK4 step per 0.5 ms (converged, see tests)
    limits:
      min_abs_sin_alpha: 0.1     # [-] assumed: mechanical stops keep the legs off the singularity
    initial:
      end_effector_m: [0.0, 0.02]      # [m] assumed: start under the optical axis (image centre)
