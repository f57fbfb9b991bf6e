"""Visual PID controller (eq. 44, 2 kHz) and reference node of the pprobot rig."""
