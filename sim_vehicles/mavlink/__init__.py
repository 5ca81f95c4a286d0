"""The simulated vehicles' MAVLink side: endpoints, streams, handlers."""
