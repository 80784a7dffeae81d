"""The FB agent plugin for ufo: forward-backward representations with conditional policy regularisation and
an auxiliary critic (UFO-FB / BFM-Zero's FB-CPR). Public surface: `FBAgent`, `FBConfig`, `PRESETS`."""

__version__ = "0.1.0"
