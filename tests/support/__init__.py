"""Helpers every test folder shares: free loopback ports, readiness waits, a real
``sim-vehicles`` process and a pymavlink client (tests/support/{ports,procs,mavlink}.py), the
offline twins of the SIL runs and reading run directories (offline_twin.py, run_dir.py)."""
