"""The perception stages under their former name, for ``helpcue_export.real_input`` (the
bundle's build inputs, which import them from here). New code imports
:mod:`helpcue.perception`."""

from __future__ import annotations

from helpcue.perception import AudioStage, PerceptionOptions

__all__ = ["AudioStage", "PerceptionOptions"]
