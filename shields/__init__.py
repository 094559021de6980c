"""Safety shields: the NCBF filter (``certify``) and PettingZoo wrappers around it."""

from shields.batch import BatchReport, FilterBatch
from shields.ncbf import NCBFFilter, ShieldConfig, ShieldReport
from shields.wrapper import SHIELDS, CircleCBFShield, NCBFShield, NoShield, make_shield

__all__ = ["BatchReport", "FilterBatch", "NCBFFilter", "ShieldConfig", "ShieldReport", "NCBFShield", "CircleCBFShield",
           "NoShield", "make_shield", "SHIELDS"]
