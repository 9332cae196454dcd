"""Precision, recall and F1 of binary decisions, with grouped bootstrap intervals.

The implementation is runtime code shared with the batch scorer: :mod:`helpcue.scoring.metrics`.
"""

from __future__ import annotations

from helpcue.scoring.metrics import best_threshold, bootstrap_f1_ci, prf

__all__ = ["best_threshold", "bootstrap_f1_ci", "prf"]
