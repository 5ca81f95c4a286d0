"""One vehicle's agent: the control law, the mission state machine, ports."""
