"""What a deployment may be, in plain numbers: the paper's default field and the limits
every deployment keeps. No numpy or networkx here: the command line's options and help
read these before anything is built (``ugv/plant/deployment.py`` builds the fields)."""

from __future__ import annotations

from wsan_nav.dbc import MAX_NODE_ID, UNASSIGNED_LEVEL
from wsan_nav.ugv.adc import check_int

DEFAULT_NODES = 400
DEFAULT_AREA = (800.0, 600.0)
DEFAULT_DENSITY = 10.0
MAX_NODES = MAX_NODE_ID + 1  # node ids fit the frame id's sender bits
MAX_HOPS = UNASSIGNED_LEVEL - 1  # the highest level a LEVEL frame can carry
MAX_SEED = 2**32 - 1  # the firmware's PRNG (XorShift32) takes 32-bit seeds
MAX_EDGES = 2_000_000  # a unit-disk graph larger than this would not fit in memory


def check_seed(seed: object) -> int:
    """A seed that numpy and the firmware's 32-bit PRNG both take as it is."""
    return check_int("seed", seed, 0, MAX_SEED)
