"""DEM on a real engine: Talbot-graded sphere specimens and drained triaxial tests in YADE.

``TestSpec`` describes a specimen and test (walls or a periodic cell; :func:`table1_specimen` gives the
paper's specimens); ``run(spec)`` prepares it and shears it in YADE, returning a triaxds schema dataset
with the evidence that the shearing was quasi-static (:mod:`triaxds.dem.quasistatic`); ``campaign(specs)``
runs many on dask.distributed with a resumable cache (:func:`estimate_cost` beforehand);
``load_campaign()`` returns the shipped campaign (``triaxds/data/dem_campaign.nc``).  The method and the
choices behind the defaults are in docs/dem.md.
"""

from __future__ import annotations

from .campaign import campaign, estimate_cost, failures, load_campaign
from .runner import prepare, run
from .spec import PAPER_MU_INI, TABLE1, TestSpec, campaign_specs, table1_specimen

__all__ = [
    "PAPER_MU_INI",
    "TABLE1",
    "TestSpec",
    "campaign",
    "campaign_specs",
    "estimate_cost",
    "failures",
    "load_campaign",
    "prepare",
    "run",
    "table1_specimen",
]
