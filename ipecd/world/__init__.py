"""The simulated world: true robot and towed trailer, bumps, systematic errors, sensors, scenarios.

Pure (no bus, clock or file beyond reading a scenario). `load_scenario` validates a scenario file;
`WorldSim(scenario, cfg, run)` steps one run a SYNC period at a time into (Sample, Truth).
"""

from ipecd.world.scenario import Faults, Run, Scenario, load_scenario
from ipecd.world.sim import WorldSim

__all__ = ["Faults", "Run", "Scenario", "WorldSim", "load_scenario"]
