"""The simulated autopilot: modes, offboard, position hold, parameters."""
