"""Which recogniser class serves each speech backend, and building one.

The recogniser interface, the options and the vosk and pocketsphinx backends are
:mod:`helpcue.audio.asr`; faster-whisper is :mod:`helpcue.audio.whisper`, which implements
that interface. This module names the class of each :class:`~helpcue.audio.asr.AsrBackend`,
so it is the one that imports both, and neither imports the other's importer: the
interface does not depend on its implementations.
"""

from __future__ import annotations

import logging

from helpcue.audio.asr import (
    BACKENDS,
    AsrBackend,
    AsrOptions,
    PocketsphinxRecognizer,
    Recognizer,
    VoskRecognizer,
)
from helpcue.audio.whisper import FasterWhisperRecognizer
from helpcue.errors import ParameterError

__all__ = ["create_recognizer", "recognizer_class"]

logger = logging.getLogger(__name__)

_CLASSES: dict[str, type[Recognizer]] = {
    AsrBackend.FASTER_WHISPER: FasterWhisperRecognizer,
    AsrBackend.VOSK: VoskRecognizer,
    AsrBackend.POCKETSPHINX: PocketsphinxRecognizer,
}


def recognizer_class(backend: str) -> type[Recognizer]:
    """The recogniser class of ``backend`` (one of :data:`~helpcue.audio.asr.BACKENDS`), for
    its class attributes (``shareable``, ``supports_streaming``) before one is built.
    Imports no backend package."""
    if backend not in _CLASSES:
        raise ParameterError(f"unknown backend {backend!r}; expected one of {', '.join(BACKENDS)}",
                             field="asr.backend")
    return _CLASSES[backend]


def create_recognizer(options: AsrOptions | None = None) -> Recognizer:
    """Build the recognizer ``options`` describe (models are loaded once per process)."""
    o = options or AsrOptions()
    rec = recognizer_class(o.backend)(o)
    logger.debug("recognizer %s ready", rec.name)
    return rec
