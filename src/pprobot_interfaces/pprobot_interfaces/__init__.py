"""The pprobot graph contract: topic names, message types, QoS profiles, joint names, frame ids and message <-> numpy conversions (common_interfaces only)."""
