"""ufo core: contracts, registry, robot specs, motion data, simulation and the `ufo` command line.

Algorithms, robots and extra data formats are plugins; this package never imports one by name.
"""

__version__ = "0.1.0"
