"""Simulated multirotor autopilots that speak MAVLink. Imports nothing from mavformation."""
