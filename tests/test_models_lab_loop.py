"""The README's retrain → validate → canary → promote → rollback loop, run as written for
a bundle named ``lab`` against a real server on port 0 whose default bundle is
``default``: the commands are read out of README.md and run one by one (paths, the
server's address and the fast training options filled in), and after each the test
checks what new sessions get. The promotion survives a restart (``--state-file``);
``helpcue score`` and ``helpcue evaluate --from-server`` use the promoted version."""

from __future__ import annotations

import json
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from helpcue.server.config import ServerConfig
from helpcue_export.training_sets import real_input_sessions
from models_testing import session_ids, started, two_bundle_repository
from server_testing import OPENFACE_V1, REPO, RunningServer

README = REPO / "README.md"


def readme_loop() -> list[list[str]]:
    """The commands of the README's model-versions block, comments dropped."""
    section = README.read_text(encoding="utf-8").split("## Model versions", 1)[1].split("\n## ", 1)[0]
    block = section.split("```", 2)[1]
    return [shlex.split(line.split("  #", 1)[0]) for line in block.strip().splitlines() if line.strip()]


@pytest.mark.slow
def test_the_readme_loop_for_a_bundle_named_lab(tmp_path: Path) -> None:
    commands = readme_loop()
    assert [" ".join(c[:3]) for c in commands] == [
        "python -m helpcue_export.build_bundle", "helpcue models validate", "helpcue models load",
        "helpcue models canary", "helpcue models list", "helpcue models set-default", "helpcue score --from-server",
        "helpcue models rollback"]
    models = tmp_path / "models"
    shutil.copytree(two_bundle_repository() / "default", models / "default")  # what the server serves
    # A lab's labelled recordings: real-input sessions (real gaze, speech through our ASR).
    for i, folder in enumerate(real_input_sessions("train")[:12], 1):
        shutil.copytree(folder, tmp_path / "rec" / f"p{i:02d}")
    transcript = tmp_path / "p07_transcript.csv"
    transcript.write_text("start_s,end_s,text\n0.02,0.08,can you help me\n", encoding="utf-8")
    config = ServerConfig(port=0, metrics_port=None, models_dir=models, bundles=("default:1",),
                          warm_up_perception=False, state_file=tmp_path / "serving.json")
    inside, outside = session_ids(10.0)

    srv = RunningServer(config).__enter__()
    try:
        def run(argv: list[str]) -> subprocess.CompletedProcess[str]:
            if argv[0] == "python":
                # The folders' transcript.csv is already what the server's speech stage heard in
                # their speech.wav (real_input); training from it keeps this loop within minutes.
                argv = [sys.executable, *argv[1:], "--models-dir", str(models), "--no-text-report",
                        "--folder-speech", "transcript"]
                argv = [p for a in argv for p in ([str(f) for f in sorted(tmp_path.glob(a))] if a.startswith("rec/")
                                                   else [a])]
            elif argv[:2] == ["helpcue", "models"]:
                extra = ["--models-dir", str(models)] if "--local" in argv else ["--target", srv.target]
                argv = [sys.executable, "-m", "helpcue.cli", *argv[1:], *extra]
            else:  # helpcue score --from-server ADDRESS INPUT --out DIR
                argv = [sys.executable, "-m", "helpcue.cli", *argv[1:], "--models-dir", str(models), "--no-plot"]
                argv[argv.index("--from-server") + 1] = srv.target
                argv[argv.index("p07.csv+p07_transcript.csv")] = f"{OPENFACE_V1}+{transcript}"
                argv[argv.index("--out") + 1] = str(tmp_path / "results")
            done = subprocess.run(argv, capture_output=True, text=True, cwd=REPO, timeout=300)
            assert done.returncode == 0, (argv, done.stdout, done.stderr)
            return done

        # Retrain: the build step writes models/lab/1.
        run(commands[0])
        assert json.loads((models / "lab" / "1" / "manifest.json").read_text())["name"] == "lab"
        assert "valid: lab version 1" in run(commands[1]).stdout
        run(commands[2])  # loaded; not yet what robots get
        assert started(srv.target, outside) == started(srv.target, inside) == ("default", 1)
        # Canary across bundle names: the sessions that name no bundle, by their bucket.
        run(commands[3])
        assert started(srv.target, inside) == ("lab", 1)
        assert started(srv.target, outside) == ("default", 1)
        assert started(srv.target, inside, bundle="default") == ("default", 1)  # it named its bundle
        listing = run(commands[4]).stdout
        assert "server default: default version 1 (sessions that name no bundle); canary lab version 1 at 10 %" \
            in listing, listing
        # Promote: lab 1 is the server's default.
        assert "server default: default version 1 -> lab version 1" in run(commands[5]).stdout
        assert started(srv.target, outside) == started(srv.target, inside) == ("lab", 1)
        assert started(srv.target, outside, bundle="default") == ("default", 1)
        # ... and stays so across a restart with the same flags.
        srv.__exit__(None, None, None)
        srv = RunningServer(config).__enter__()
        assert started(srv.target, outside) == ("lab", 1)
        # Scoring and evaluation follow the server's promoted version, and say so.
        out = run(commands[6]).stdout
        assert out.splitlines()[0].startswith(f"bundle: lab v1 ({models / 'lab' / '1'}), the default of the server "
                                              f"at {srv.target}"), out
        summary = json.loads((tmp_path / "results" / "summary.json").read_text())["recordings"][0]
        assert (summary["bundle"], summary["bundle_version"]) == ("lab", 1)
        assert summary["bundle_source"] == f"the default of the server at {srv.target}"
        evaluated = subprocess.run([sys.executable, "-m", "helpcue.cli", "evaluate", "--from-server", srv.target,
                                    "--models-dir", str(models), "--out", str(tmp_path / "reports")],
                                   capture_output=True, text=True, cwd=REPO, timeout=300)
        assert evaluated.returncode == 0, evaluated.stderr
        assert evaluated.stdout.startswith("bundle: lab v1 (")
        assert json.loads((tmp_path / "reports" / "evaluation.json").read_text())["bundle"] == "lab"
        # Roll back: default 1 again, for every new session that names no bundle.
        assert "server default: lab version 1 -> default version 1" in run(commands[7]).stdout
        assert started(srv.target, outside) == started(srv.target, inside) == ("default", 1)
        state = json.loads(config.state_file.read_text()) if config.state_file else {}
        assert state["server"] == {"default_bundle": "default", "history": [], "canary": None}
    finally:
        srv.__exit__(None, None, None)


def test_scoring_says_which_bundle_it_used_without_a_server(tmp_path: Path) -> None:
    models = two_bundle_repository()
    run = subprocess.run([sys.executable, "-m", "helpcue.cli", "score", str(OPENFACE_V1), "--out",
                          str(tmp_path / "o"), "--models-dir", str(models), "--no-plot"],
                         capture_output=True, text=True, cwd=REPO, timeout=300)
    assert run.returncode == 0, run.stderr
    first = run.stdout.splitlines()[0]
    assert first == (f"bundle: default v1 ({models / 'default' / '1'}), the highest version of 'default' in the "
                     "models folder"), first
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())["recordings"][0]
    assert summary["bundle_source"] == "the highest version of 'default' in the models folder"
    run = subprocess.run([sys.executable, "-m", "helpcue.cli", "evaluate", "--bundle", "lab", "--models-dir",
                          str(models), "--out", str(tmp_path / "r")], capture_output=True, text=True, cwd=REPO,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith(f"bundle: lab v1 ({models / 'lab' / '1'}), its highest version in the models folder")
