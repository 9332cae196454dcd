"""``helpcue score --ray [ADDRESS]``: recordings scored on a Ray cluster.

As Ray's batch-inference guide recommends for a model that is costly to load, each Ray
worker is an actor (:class:`RecordingScorer`, one CPU) that loads the bundle once and then
scores one recording after another with :func:`helpcue.scoring.runner.score_input` — the
very code local scoring runs, so the estimates are the same. The driver keeps every actor
busy (one recording in flight each) and reports each recording as it finishes, so the
progress bar and the failures are those of local scoring: a recording that cannot be read
or scored is a failure under its name (its error as locally); an actor that dies (its node
went away) fails the recording it held, ``ray: ...``, and the others go on.

Files. An actor writes a recording's folder (``timeline.csv``, ``timeline.jsonl``,
``utterances.csv``, ``summary.json``, ``timeline.png``) into a temporary folder of its own
node with :func:`helpcue.scoring.outputs.write_recording`, and returns their bytes; the
driver writes them under ``--out``, so the output folder is on the driver's machine
whichever node scored, with the same bytes local scoring writes (``summary.json``'s
``timings_s`` and ``speed_x_real_time`` are wall-clock figures, as different from one local
run to the next). The inputs are read by the node that scores them: on a cluster of
several machines they must be at the same path on every node (a shared file system).

``ADDRESS``: a running cluster (``HOST:PORT`` of its head, as ``ray start --head`` prints,
or ``ray://HOST:PORT``); without it, the cluster ``RAY_ADDRESS`` names, else a Ray started
on this machine for the run. Ray itself is the ``cluster`` extra (``pip install
helpcue[cluster]``).
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from helpcue.errors import BackendError, HelpcueError

__all__ = ["RecordingScorer", "score_on_ray"]

logger = logging.getLogger(__name__)

#: What the driver gets for one recording: the folder's files (name → bytes), the summary,
#: the result (for the run's pooled scores) and the error (None when scored).
Scored = tuple[dict[str, bytes] | None, Any, Any, str | None]


class RecordingScorer:
    """One Ray actor: the bundle loaded once, then recordings scored one at a time."""

    def __init__(self, bundle_folder: str, verbose: int) -> None:
        import sys

        from helpcue.engine import NeedEngine

        logging.basicConfig(level=logging.WARNING - 10 * min(verbose, 2), stream=sys.stderr,
                            format="%(asctime)s %(levelname)s %(name)s: %(message)s")
        self.engine = NeedEngine.load(Path(bundle_folder))

    def score(self, spec: Any, options: Any, plot: bool) -> Scored:
        """The files, summary and result of ``spec`` (or its error): never raises for a bad recording."""
        from helpcue.scoring.outputs import write_recording
        from helpcue.scoring.runner import score_input

        try:
            result = score_input(spec, self.engine, options)
            with tempfile.TemporaryDirectory(prefix="helpcue-ray-") as tmp:
                folder = Path(tmp) / spec.name
                summary = write_recording(result, folder, plot=plot)
                files = {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}
            return files, summary, result, None
        except HelpcueError as exc:
            return None, None, None, str(exc)
        except Exception as exc:  # a bug or a library failure on one file must not stop the others
            logger.exception("scoring %s failed", spec.name)
            return None, None, None, f"{type(exc).__name__}: {exc}"


def _ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise BackendError(f"--ray needs Ray: pip install 'helpcue[cluster]' ({exc})", field="--ray") from None
    return ray


def score_on_ray(specs: Sequence[Any], options: Any, *, bundle_folder: Path, out: Path, plot: bool,
                 address: str | None, verbose: int = 0,
                 done: Callable[[Any, tuple[Any, Any, str | None]], object] | None = None
                 ) -> dict[str, tuple[Any, Any, str | None]]:
    """Score ``specs`` on the Ray cluster at ``address`` (module docstring), writing each
    recording's folder under ``out``; (summary, result, error) per recording name, as
    local scoring returns them. ``done(spec, outcome)`` is called as each finishes."""
    ray = _ray()
    if not ray.is_initialized():
        local = {} if address else {"include_dashboard": False}
        ray.init(address=address or None, logging_level=logging.WARNING, log_to_driver=verbose > 0, **local)
    cpus = int(ray.cluster_resources().get("CPU", 1))
    actor = ray.remote(num_cpus=1)(RecordingScorer)
    actors = [actor.remote(str(bundle_folder), verbose) for _ in range(max(1, min(cpus, len(specs))))]
    results: dict[str, tuple[Any, Any, str | None]] = {}
    pending = list(specs)
    running: dict[Any, tuple[Any, Any]] = {}

    def submit(a: Any) -> None:
        if pending:
            spec = pending.pop(0)
            running[a.score.remote(spec, options, plot)] = (spec, a)

    for a in actors:
        submit(a)
    while running:
        ready, _ = ray.wait(list(running), num_returns=1)
        ref = ready[0]
        spec, a = running.pop(ref)
        try:
            files, summary, result, error = ray.get(ref)
        except Exception as exc:  # the actor or its node died: this recording fails, the rest go on
            files, summary, result, error = None, None, None, f"ray: {type(exc).__name__}: {exc}"
            a = actor.remote(str(bundle_folder), verbose)
        if files is not None:
            folder = out / spec.name
            folder.mkdir(parents=True, exist_ok=True)
            for name, data in files.items():
                (folder / name).write_bytes(data)
        results[spec.name] = (summary, result, error)
        if done is not None:
            done(spec, results[spec.name])
        submit(a)
    for a in actors:
        ray.kill(a)
    return results
