"""wetwell: data-driven energy optimisation of a wastewater pumping station."""

from wetwell.config import Station, load_station

__all__ = ["Station", "load_station"]
__version__ = "0.1.0"
