"""mavstealth: a MAVLink mission planner for UAV swarms that shape their radar cross section.

The numerical core (``scenario``, ``detection``, ``scattering``, ``formation``, the planner
modules) imports numpy and scipy only; MAVLink, files, MCAP and the CLI sit at the edge.
"""

__version__ = "0.1.0"
