"""Adapters from the agent's ports to the real world: MAVLink (pymavlink) and Zenoh."""
