"""A mission's channels as its traces name them: the network, a UGV's internal channel,
and the simulation's (``SIM_*`` frames). Light to import: the command line's choices
list them; ``bus/trace.py`` records and reads them.
"""

from __future__ import annotations

NETWORK, INTERNAL, SIMULATION = "net", "ugv", "sim"
CHANNELS = (NETWORK, INTERNAL, SIMULATION)
