"""mavformation: decentralized MPC formation flight (Viana et al., ICUAS 2015) over MAVLink."""

__version__ = "0.1.0"
