"""The TeCH agent plugin for ufo (temporal-distance representation, goal-progress reward). The agent is
built in the TeCH issue; until then this distribution installs and is discovered, but registers no agent."""

__version__ = "0.1.0"
