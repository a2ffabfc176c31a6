"""Vehicle identification from flight logs (``roam-mav identify``).

    from roam_mav.logs import read_log
    from roam_mav.identify import identify
    r = identify([read_log("flight.tlog")], mass_kg=0.8)
    r.params["vehicle.thrust_max_n"]      # {"value": ..., "std": ..., "fit": {...}}

The fits and their definitions: :mod:`roam_mav.identify.fit`; the config keys:
:mod:`roam_mav.identify.core`; the command line: :mod:`roam_mav.identify.cli`.
"""

from .core import Identification, identify

__all__ = ["Identification", "identify"]
