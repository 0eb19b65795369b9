"""BIDS export of a trial store (BIDS 1.11: the EMG datatype of BEP042) and the official
validator's check of it."""

from __future__ import annotations

from .dataset import BIDS_VERSION, export_bids
from .validator import ValidatorResult, run_validator

__all__ = ["export_bids", "BIDS_VERSION", "run_validator", "ValidatorResult"]
