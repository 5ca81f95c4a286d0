"""The agent's MAVLink adapter (the only user of pymavlink)."""
