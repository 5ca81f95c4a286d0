"""mavformation: decentralized MPC formation flight (Viana et al., ICUAS 2015) as a MAVLink SIL swarm."""

__version__ = "0.1.0"
