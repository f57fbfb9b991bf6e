"""Real-time plant simulator node of the pprobot rig: dynamics, encoders and synthetic camera."""
