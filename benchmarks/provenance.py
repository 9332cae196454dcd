"""What every saved benchmark result records about how it was measured: the one copy lives
in :mod:`helpcue_export.provenance` (the reports use it too); the benchmarks import it from
here, beside them."""

from __future__ import annotations

from helpcue_export.provenance import load_average, provenance

__all__ = ["load_average", "provenance"]
