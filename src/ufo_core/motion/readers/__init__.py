"""Built-in motion file readers (MotionSource implementations), registered by `ufo_core.builtin_plugin`."""

from ufo_core.motion.readers.csv import CsvSource
from ufo_core.motion.readers.npz import NpzSource
from ufo_core.motion.readers.pkl import PickleSource

__all__ = ["CsvSource", "NpzSource", "PickleSource"]
