"""The FB agent plugin for ufo (forward-backward representations with conditional policy regularisation
and an auxiliary critic). The agent itself is built in the FB issue; until then this distribution installs
and is discovered, but registers no agent."""

__version__ = "0.1.0"
