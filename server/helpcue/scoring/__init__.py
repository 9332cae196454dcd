"""Batch scoring of recordings with the engine the robots use (``helpcue score``).

:mod:`~helpcue.scoring.inputs` (what a recording is), :mod:`~helpcue.scoring.options`
(how it is scored), :mod:`~helpcue.scoring.runner` (score one: :func:`score_input`),
:mod:`~helpcue.scoring.files` (file recordings as the stream a client would send),
:mod:`~helpcue.scoring.stream_ends` (streams that end apart),
:mod:`~helpcue.scoring.offline` (a recording's inputs through the server's own op-stream
driver), :mod:`~helpcue.scoring.stages` (vision and speech on their own threads),
:mod:`~helpcue.scoring.replay` (MCAP session recordings), :mod:`~helpcue.scoring.outputs`
(timelines, summaries, scores),
:mod:`~helpcue.scoring.plot` (the PNG), :mod:`~helpcue.scoring.metrics` (precision,
recall, F1), :mod:`~helpcue.scoring.on_ray` (``--ray``: the same on a Ray cluster). See ``docs/scoring.md``.
"""

from __future__ import annotations

from helpcue.scoring.inputs import ScoreInput, parse_input, resolve_inputs
from helpcue.scoring.runner import ScoredUtterance, ScoreOptions, ScoreResult, score_input

__all__ = ["ScoreInput", "ScoreOptions", "ScoreResult", "ScoredUtterance", "parse_input", "resolve_inputs",
           "score_input"]
