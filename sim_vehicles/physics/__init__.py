"""The simulated vehicles' physics: pure (no sockets, clock or MAVLink)."""
