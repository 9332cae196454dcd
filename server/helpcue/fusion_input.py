"""What the fusion model reads: its features, in order, and their neutral values.

Per fusion tick the component stage (:mod:`helpcue.session`) gives five channels::

    mutual_gaze, confirmatory_gaze      the gaze models' outputs (0 = no pattern)
    language                            the interpolated language value (helpcue.interpolation)
    language_p                          P(help) of the utterance in force (neutral: none, or past the horizon)
    language_recency                    how recently it ended: 1 - dt/H, 0 past the horizon or none

:class:`FeatureLayout` turns them into the model's input row (``FusionParams.layout``):

* ``window`` (the paper's): the last ``window_len`` ticks of (mutual, confirmatory,
  language), oldest first, time-major ``[m0, c0, l0, m1, c1, l1, ...]``;
* ``conversation``: the last ``window_len`` ticks of (mutual, confirmatory), oldest
  first ``[m0, c0, m1, c1, ...]``, then ``language, language_p, language_recency`` at
  this tick only: the language evidence is what the user said last, not what they said
  over the window.

Before the window is full it is padded with the neutral values (0 for the gaze models).
The server's sessions build one row at a time (:meth:`FeatureLayout.row`), training
builds every row of a recording at once (:meth:`FeatureLayout.rows`); a test holds them
equal. Every feature is evidence of need (more of it never lowers P(need): the default
fusion is monotone increasing in each), and none counts from the session's start. Past
the language horizon (``LanguageParams.horizon_s``) every language feature is neutral: an
utterance's evidence lasts that long at most, however the fusion was trained.
"""

from __future__ import annotations

import numpy as np

from helpcue.params import CONVERSATION_LANGUAGE_FEATURES, EngineParams, FusionParams

__all__ = ["CHANNELS", "FeatureLayout"]

#: The per-tick channels of the component stage, in this order.
CHANNELS: tuple[str, ...] = ("mutual_gaze", "confirmatory_gaze", "language", "language_p", "language_recency")
_MODALITY_OF = {"mutual_gaze": 0, "confirmatory_gaze": 1, "language": 2, "language_p": 2, "language_recency": 2}


class FeatureLayout:
    """The fusion input of ``fusion`` with the bundle's ``language_neutral`` (module docstring)."""

    def __init__(self, fusion: FusionParams, language_neutral: float) -> None:
        self.kind = fusion.layout
        self.window_len = w = fusion.window_len
        self.n_features = fusion.n_features
        self.channel_neutral = np.array([0.0, 0.0, language_neutral, language_neutral, 0.0], dtype=np.float32)
        if self.kind == "conversation":
            names = [f"{c}[{i - w + 1}]" for i in range(w) for c in CHANNELS[:2]]
            names += list(CONVERSATION_LANGUAGE_FEATURES)
        else:
            names = [f"{c}[{i - w + 1}]" for i in range(w) for c in CHANNELS[:3]]
        #: Feature names, ``mutual_gaze[-19]`` ... ``language_recency``.
        self.names: tuple[str, ...] = tuple(names)
        channel = [n.split("[", 1)[0] for n in names]
        #: Columns of each modality (mutual, confirmatory, language) and their neutral values.
        self.modality_columns = [np.array([i for i, c in enumerate(channel) if _MODALITY_OF[c] == m]) for m in range(3)]
        self.neutral_row = np.array([self.channel_neutral[CHANNELS.index(c)] for c in channel], dtype=np.float32)

    @classmethod
    def of(cls, params: EngineParams) -> FeatureLayout:
        """The layout of a bundle's engine parameters."""
        return cls(params.fusion, params.language.neutral)

    def row(self, window: np.ndarray, now: np.ndarray) -> np.ndarray:
        """One input row: ``window`` (window_len, 3) of (mutual, confirmatory, language),
        oldest first, and ``now`` the five channels at this tick."""
        if self.kind == "conversation":
            return np.concatenate([window[:, :2].reshape(-1), now[2:5]]).astype(np.float32)
        return np.asarray(window, dtype=np.float32).reshape(-1).copy()

    def rows(self, channels: np.ndarray) -> np.ndarray:
        """Every tick's input row, (n, n_features) float32, from ``channels`` (n, 5) of one
        recording in tick order (neutral-padded before the window is full)."""
        c = np.asarray(channels, dtype=np.float32).reshape(-1, len(CHANNELS))
        n, w = len(c), self.window_len
        width = 2 if self.kind == "conversation" else 3
        pad = np.tile(self.channel_neutral[:width], (w - 1, 1))
        full = np.vstack([pad, c[:, :width]])
        idx = np.arange(n)[:, None] + np.arange(w)[None, :]
        windows = full[idx].reshape(n, width * w)
        if self.kind == "conversation":
            windows = np.hstack([windows, c[:, 2:5]])
        out: np.ndarray = np.ascontiguousarray(windows, dtype=np.float32)
        return out
