"""Sessions and recordings in a Rerun viewer (``helpcue serve --viewer``, ``helpcue view``).

:mod:`~helpcue.viewer.layout` (the entity tree, timeline and blueprint),
:mod:`~helpcue.viewer.session_log` (one session's outputs as Rerun data),
:mod:`~helpcue.viewer.live` (the server's observer, and its logger process
:mod:`~helpcue.viewer.logger_process`), :mod:`~helpcue.viewer.offline` (MCAP and scored
recordings), :mod:`~helpcue.viewer.rerun_app` (the wheel's viewer programs). The viewer is
an optional extra (``pip install 'helpcue[viewer]'``, the pinned ``rerun-sdk``); nothing
here imports Rerun until a viewer is asked for, and :func:`require_rerun` says in one
message when it is missing. See ``docs/viewer.md``.
"""

from __future__ import annotations

from helpcue.viewer.rerun_app import INSTALL_HINT, require_rerun

__all__ = ["INSTALL_HINT", "require_rerun"]
