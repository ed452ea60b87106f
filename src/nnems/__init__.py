"""nnems: a neural-network energy management system for islanded PV-battery microgrids."""

__version__ = "0.1.0"
