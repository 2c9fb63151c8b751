"""The simulator: an Ackermann vehicle on a scripted drive, its sensors, and ROS logs of them.

``simulate(scenario, out, seed)`` writes a log, a graphloc configuration for it and the
ground truth; ``list_scenarios()`` names the scenarios in config/scenarios/.
"""

from graphloc.sim.run import SimResult, simulate
from graphloc.sim.scenarios import Scenario, find_scenario, list_scenarios, load_scenario

__all__ = ["Scenario", "SimResult", "find_scenario", "list_scenarios", "load_scenario",
           "simulate"]
