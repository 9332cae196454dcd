"""Helpers of the model-repository tests: small real bundles, a server on them, streams.

:func:`small_repository` trains (once per test run, shared by the pytest-xdist workers) a repository of small, fast
bundles with the real two-stage training (Naive Bayes text model, a 10-tree forest, six
simulated participants): ``lab`` versions 1 and 2 (same engine parameters, different
seeds: a migration between them restores the session state) and version 3 (another
window length: a migration to it starts a fresh window). The fusion runs at 4 Hz so
that a few seconds of streaming give many estimates. :func:`two_bundle_repository` has
two bundles of the same kind: ``default`` version 1 (the server's default bundle) and
``lab`` version 1, for moving the server's default across bundle names. Tests read
these folders and copy a version before changing it.
"""

from __future__ import annotations

import atexit
import fcntl
import functools
import json
import os
import shutil
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from helpcue.bundle import MANIFEST, file_sha256, write_digest_file
from helpcue.params import EngineParams, FusionParams, LanguageParams
from helpcue.server.config import ServerConfig
from helpcue.server.models.registry import canary_bucket
from helpcue_client import Client
from helpcue_client import messages as m
from helpcue_client.proto import helpcue_pb2 as pb

BUNDLE = "lab"
RATE_HZ = 4.0


def _params(window_len: int) -> EngineParams:
    return EngineParams(language=LanguageParams(interpolation="linear", horizon_s=15.0, neutral=0.0),
                        fusion=FusionParams(rate_hz=RATE_HZ, window_len=window_len, threshold=0.5))


#: The folder the xdist workers of one run share (``PYTEST_XDIST_TESTRUNUID``, which
#: xdist sets in each worker); tests/conftest.py removes it when the run ends.
SHARED_RUN_DIR = "helpcue-tests-{}"


def _built_once(name: str, build: Callable[[Path], None]) -> Path:
    """The folder ``build`` fills, built once per test run. Without xdist: a temporary
    folder, removed at exit. Under xdist: the first worker to ask builds it while holding
    a lock and the others wait for it, so a two-worker run trains it once, not twice."""
    run = os.environ.get("PYTEST_XDIST_TESTRUNUID")
    if run is None:
        root = Path(tempfile.mkdtemp(prefix="helpcue-models-"))
        atexit.register(shutil.rmtree, root, True)
        build(root)
        return root
    shared = Path(tempfile.gettempdir()) / SHARED_RUN_DIR.format(run)
    shared.mkdir(exist_ok=True)
    root, done = shared / name, shared / f"{name}.done"
    with (shared / f"{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if not done.is_file():
            shutil.rmtree(root, ignore_errors=True)  # a worker that failed half-way
            root.mkdir()
            build(root)
            done.touch()
    return root


@functools.cache
def small_repository() -> Path:
    """A models folder with ``lab`` versions 1, 2 (window 20) and 3 (window 12)."""
    return _built_once("small_repository", _build_small_repository)


def _build_small_repository(root: Path) -> None:
    from helpcue_export.build_bundle import BuildSpec, build_bundle
    from helpcue_export.fusion_models import FusionSpec
    from helpcue_export.text_models import TextModelSpec
    from helpcue_export.train_fusion import ForestSpec

    for version, seed, window in ((1, 0, 20), (2, 1, 20), (3, 2, 12)):
        build_bundle(BuildSpec(name=BUNDLE, version=version, seed=seed, text=TextModelSpec(kind="naive_bayes"),
                               engine=_params(window), forest=ForestSpec(n_estimators=10, n_jobs=1),
                               n_train_participants=6, n_heldout_participants=3, cv_folds=3, text_report=False,
                               real_input=False, fusion=FusionSpec(max_iter=30), force=True),
                     root)


@functools.cache
def two_bundle_repository() -> Path:
    """A models folder with ``default`` version 1 and ``lab`` version 1 (window 20, 4 Hz)."""
    return _built_once("two_bundle_repository", _build_two_bundle_repository)


def _build_two_bundle_repository(root: Path) -> None:
    from helpcue_export.build_bundle import BuildSpec, build_bundle
    from helpcue_export.fusion_models import FusionSpec
    from helpcue_export.text_models import TextModelSpec
    from helpcue_export.train_fusion import ForestSpec

    for name, seed in (("default", 5), (BUNDLE, 0)):
        build_bundle(BuildSpec(name=name, version=1, seed=seed, text=TextModelSpec(kind="naive_bayes"),
                               engine=_params(20), forest=ForestSpec(n_estimators=10, n_jobs=1),
                               n_train_participants=6, n_heldout_participants=3, cv_folds=3, text_report=False,
                               real_input=False, fusion=FusionSpec(max_iter=30), force=True),
                     root)


def repository_config(repo: Path) -> ServerConfig:
    """A server on free ports serving version 1 of the small bundle in ``repo``."""
    return ServerConfig(port=0, metrics_port=0, models_dir=repo, bundles=(f"{BUNDLE}:1",), warm_up_perception=False)


def copy_version(src: Path, dest_root: Path, version: int) -> Path:
    """A copy of the bundle folder ``src`` as ``version`` of its bundle under ``dest_root``
    (the same model files under a new version number; for corrupting them in tests)."""
    manifest = json.loads((src / MANIFEST).read_text())
    dest = dest_root / str(manifest["name"]) / str(version)
    shutil.copytree(src, dest, ignore=shutil.ignore_patterns("ds1"))
    manifest["version"] = version
    write_manifest(dest, manifest)
    return dest


def read_manifest_json(folder: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((folder / MANIFEST).read_text())
    return data


def write_manifest(folder: Path, manifest: dict[str, Any]) -> None:
    """Write ``manifest`` as a build would: with its digest beside it (``bundle.sha256``),
    so the folder is a consistent bundle whose other checks the tests exercise."""
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    write_digest_file(folder, manifest)


def rehash(folder: Path, name: str) -> None:
    """Record the current sha256 of ``name`` in the manifest (a consistent but changed file)."""
    manifest = read_manifest_json(folder)
    manifest["files"][name] = file_sha256(folder / name)
    write_manifest(folder, manifest)


def gaze(t_s: float) -> pb.ClientMessage:
    """A gaze sample that alternates between the task and the robot every 2 s."""
    down = int(t_s / 2.0) % 2 == 0
    return m.gaze_sample(t_s, 0.02, 0.45 if down else 0.0)


class Stream:
    """A session in a thread that sends a gaze sample every ``step_s`` of real time (with
    originating times at 30 Hz), optionally a Migrate, and records what comes back."""

    def __init__(self, client: Any, *, session_id: str, duration_s: float, step_s: float = 1 / 30,
                 bundle_version: int = 0, migrate_at_s: float | None = None, migrate_to: int = 0) -> None:
        self.client = client
        self.session_id = session_id
        self.duration_s = duration_s
        self.step_s = step_s
        self.bundle_version = bundle_version
        self.migrate_at_s = migrate_at_s
        self.migrate_to = migrate_to
        self.outputs: list[pb.ServerMessage] = []
        self.error: BaseException | None = None
        self.started = threading.Event()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def inputs(self) -> Iterator[pb.ClientMessage]:
        n = int(self.duration_s * 30)
        for i in range(n):
            t = i / 30.0
            if self.migrate_at_s is not None and abs(t - self.migrate_at_s) < 1e-9:
                yield m.migrate(self.migrate_to)
            yield gaze(t)
            if self._stop.wait(self.step_s):
                return

    def _run(self) -> None:
        cfg = m.session_config(session_id=self.session_id, bundle_name=BUNDLE, bundle_version=self.bundle_version,
                               lateness_budget_s=0.0, backpressure=True)
        try:
            for out in self.client.session(cfg, self.inputs()):
                if out.HasField("started"):
                    self.started.set()
                self.outputs.append(out)
        except BaseException as exc:  # recorded for the test to assert on
            self.error = exc
            self.started.set()

    def start(self) -> Stream:
        self.thread.start()
        return self

    def join(self, timeout_s: float = 60.0) -> Stream:
        self.thread.join(timeout_s)
        assert not self.thread.is_alive(), f"session {self.session_id} did not end"
        return self

    def estimates(self) -> list[pb.NeedEstimate]:
        return [o.estimate for o in self.outputs if o.HasField("estimate")]

    def kinds(self) -> list[str]:
        return [str(o.WhichOneof("kind")) for o in self.outputs]


def started(target: str, session_id: str, bundle: str = "") -> tuple[str, int]:
    """The (bundle, version) a new session gets; its estimates name the same."""
    with Client(target) as client:
        out = list(client.session(m.session_config(session_id=session_id, bundle_name=bundle),
                                  [m.gaze_sample(t / 10, 0.0, 0.0) for t in range(10)]))
    got = (out[0].started.bundle_name, out[0].started.bundle_version)
    estimates = [o.estimate for o in out if o.HasField("estimate")]
    assert estimates and {(e.bundle_name, e.bundle_version) for e in estimates} == {got}
    return got


def session_ids(percent: float) -> tuple[str, str]:
    """A session id inside the canary share and one outside it."""
    ids = [f"robot-{i}" for i in range(200)]
    inside = next(i for i in ids if canary_bucket(i) < round(percent * 100))
    outside = next(i for i in ids if canary_bucket(i) >= round(percent * 100))
    return inside, outside
