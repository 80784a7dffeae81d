"""The core registers its own readers and sampler through the same hooks as any plugin, so `ufo plugins`
shows them and a third party can see exactly how to add theirs."""

from ufo_core.motion.readers import CsvSource, NpzSource, PickleSource
from ufo_core.motion.sampler import FixedRatioSampler
from ufo_core.registry import hookimpl


@hookimpl
def ufo_motion_sources():
    return [CsvSource(), NpzSource(), PickleSource()]


@hookimpl
def ufo_samplers():
    return [FixedRatioSampler]
