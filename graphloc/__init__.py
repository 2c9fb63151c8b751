"""graphloc: localization of an Ackermann-steered vehicle, factor-graph smoother against EKF."""

__version__ = "0.1.0"
