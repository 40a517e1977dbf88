"""PHY abstraction: MIESM effective SINR (mutual_information) and BLER tables of our own IQ receiver
(tables), for the system level; validation against the IQ chain over fading (validation)."""
from radio.abstraction.mutual_information import effective_sinr_db, pscch_effective_sinr_db, pssch_effective_sinr_db, sc_fdma_sinr
from radio.abstraction.tables import BlerTable, MissingTableError, pscch_bler, pssch_bler

__all__ = ["effective_sinr_db", "pssch_effective_sinr_db", "sc_fdma_sinr", "pssch_bler", "pscch_bler", "pscch_effective_sinr_db",
           "BlerTable", "MissingTableError"]
