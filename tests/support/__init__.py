"""Helpers every test folder shares: free loopback ports, readiness waits, a real
``sim-vehicles`` process and a pymavlink client (tests/support/{ports,procs,mavlink}.py)."""
