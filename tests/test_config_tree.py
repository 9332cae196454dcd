"""One config tree, one default each: ``helpcue serve``'s and ``helpcue score``'s flags, the
docs' option tables and the client's defaults all say what the config classes say.

The flags are read by walking the argparse actions of the real parser (``helpcue.cli``), the
tables by parsing the Markdown; nothing here repeats a default.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
from pathlib import Path
from typing import Any

import pytest
from helpcue.audio.asr import BACKENDS, DEFAULT_ASR_BACKEND, AsrBackend, AsrOptions, model_dir_problem
from helpcue.cli import build_parser
from helpcue.errors import ParameterError
from helpcue.perception import PerceptionOptions
from helpcue.scoring.options import ScoreOptions
from helpcue.server.config import SECTION_OPTIONS, ServerConfig
from helpcue.server.sessions.live import SessionOptions
from helpcue.viewer.live import ViewerOptions
from helpcue_client import ConnectOptions, ModelAdminClient, sources
from helpcue_client import cli as client_cli

ROOT = Path(__file__).resolve().parents[1]


def _subparser(name: str) -> argparse.ArgumentParser:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    parser: argparse.ArgumentParser = sub.choices[name]
    return parser


def _options(parser: argparse.ArgumentParser) -> dict[str, argparse.Action]:
    return {a.dest: a for a in parser._actions if a.option_strings and a.dest != "help"}


# ---------------------------------------------------------------- serve


def test_serve_has_one_flag_per_config_option_and_leaves_every_default_to_the_config() -> None:
    actions = _options(_subparser("serve"))
    names = ServerConfig.option_names()
    assert set(names) <= set(actions)
    assert set(actions) - set(names) == {"config", "port_file"}  # not config options: where the config is
    for name in names:
        action = actions[name]
        assert action.option_strings[0] == "--" + name.replace("_", "-")
        assert action.default is None, name  # unset: the file, the environment, then the config's default


def test_serve_help_states_the_configs_defaults() -> None:
    actions = _options(_subparser("serve"))
    described = {  # options whose help says what their default means instead of its value
        "vision_models_dir", "asr_model_dir", "viewer_sessions", "bundles", "state_file", "state_store", "port",
        "metrics_port", "tokens_file", "insecure", "viewer", "viewer_rrd_dir", "perception_threads"}
    for name in ServerConfig.option_names():
        if name in described:
            continue
        assert f"default {ServerConfig.option_default(name)!r}" in (actions[name].help or ""), name
    assert "(per machine)" in (actions["perception_threads"].help or "")


def test_serve_without_flags_is_the_default_config() -> None:
    args = build_parser().parse_args(["serve"])
    overrides = {n: getattr(args, n) for n in ServerConfig.option_names() if getattr(args, n) is not None}
    assert overrides == {}
    assert ServerConfig.from_sources(overrides=overrides) == ServerConfig()


def test_every_option_default_is_the_field_default_of_its_class() -> None:
    cfg = ServerConfig()
    for name in ServerConfig.option_names():
        default = ServerConfig.option_default(name)
        if name == "viewer":
            assert default is False and cfg.viewer is None
        elif name in SECTION_OPTIONS:
            section, field = SECTION_OPTIONS[name]
            owner = PerceptionOptions() if section == "perception" else ViewerOptions()
            assert getattr(owner, field) == default, name
        else:
            assert getattr(cfg, name) == default, name
    assert cfg.perception == PerceptionOptions(asr_workers=cfg.asr_threads + cfg.realtime_threads)


def test_a_section_option_reaches_its_section_from_every_source(tmp_path: Path) -> None:
    toml = tmp_path / "server.toml"
    toml.write_text('[server]\nmax_sessions = 8\nasr_backend = "pocketsphinx"\n'
                    '[server.viewer]\nhost = "::1"\nserver_memory_limit_mb = 64\n', encoding="utf-8")
    cfg = ServerConfig.from_sources(file=toml, env={"HELPCUE_VIEWER_MAX_FPS": "2"},
                                    overrides={"viewer_web_port": "0"})
    assert cfg.max_sessions == 8 and cfg.perception.asr_backend == AsrBackend.POCKETSPHINX
    assert cfg.viewer == ViewerOptions(host="::1", server_memory_limit_mb=64, max_fps=2.0, web_port=0)
    flat = tmp_path / "flat.toml"
    flat.write_text('viewer = true\nviewer_memory_limit_mb = 64\n[perception]\nasr_backend = "pocketsphinx"\n',
                    encoding="utf-8")
    cfg = ServerConfig.from_sources(file=flat)
    assert cfg.viewer == ViewerOptions(server_memory_limit_mb=64)
    assert cfg.perception.asr_backend == "pocketsphinx"


@pytest.mark.parametrize(("text", "field"), [
    ("[server.viewer]\nmemory_limit_mb = 64\n", "viewer.memory_limit_mb"),  # the table takes the field names
    ("[server.perception]\nasr_workers = 3\n", "perception.asr_workers"),  # the server's to set
    ("[server]\nviewer_max_fps = 0\n", "viewer_max_fps"),
    ("[server.viewer]\nmax_fps = 0\n", "viewer_max_fps"),
    ("[server]\nasr_backend = \"sphinx\"\n", "asr_backend"),
])
def test_a_bad_section_key_in_a_file_is_named(tmp_path: Path, text: str, field: str) -> None:
    toml = tmp_path / "server.toml"
    toml.write_text(text, encoding="utf-8")
    with pytest.raises(ParameterError) as info:
        ServerConfig.from_sources(file=toml)
    assert info.value.field == field


def test_a_section_is_checked_when_it_is_built() -> None:
    with pytest.raises(ParameterError) as info:
        ViewerOptions(max_gaze_hz=0.0)
    assert info.value.field == "viewer.max_gaze_hz"
    with pytest.raises(ParameterError) as info:
        ServerConfig(perception="vosk")  # type: ignore[arg-type]
    assert info.value.field == "perception"


# ---------------------------------------------------------------- score


#: ``helpcue score`` flags → the options field whose default they must have.
_SCORE_FLAGS: dict[str, tuple[type[Any], str]] = {
    "max_fps": (ScoreOptions, "max_video_fps"),
    "vision_threads": (ScoreOptions, "vision_threads"),
    "lateness_budget": (ScoreOptions, "lateness_budget_s"),
    "folder_speech": (ScoreOptions, "folder_speech"),
    "vision_models_dir": (PerceptionOptions, "vision_models_dir"),
    "asr_backend": (PerceptionOptions, "asr_backend"),
    "asr_model_dir": (PerceptionOptions, "asr_model_dir"),
}
#: Flags with no config field: the run's own (inputs, outputs, bundle, camera, bag topics).
_SCORE_RUN_FLAGS = {
    "out", "names", "labels", "jobs", "bundle", "models_dir", "from_server", "token_file", "tls_ca",
    "allow_other_bundle", "fx", "fy", "cx", "cy", "center", "fps", "time_column", "vocabulary", "image_topic",
    "audio_topic", "audio_format", "audio_rate", "audio_channels", "no_plot", "no_progress", "ray", "rrd", "view",
}


def test_every_score_flag_default_is_its_options_default() -> None:
    actions = _options(_subparser("score"))
    assert set(actions) == set(_SCORE_FLAGS) | _SCORE_RUN_FLAGS  # a new flag is put in one of the two
    for dest, (cls, field) in _SCORE_FLAGS.items():
        assert actions[dest].default == getattr(cls(), field), dest
    assert actions["asr_backend"].choices == BACKENDS


def test_score_and_serve_share_their_perception_and_lateness_defaults() -> None:
    for flat, (section, field) in SECTION_OPTIONS.items():
        if section == "perception":
            assert ServerConfig.option_default(flat) == getattr(ScoreOptions().perception, field)
    assert ScoreOptions().lateness_budget_s == ServerConfig().lateness_budget_s  # "the server's", says --help
    # a session that asks for no budget gets the server's (issue 27: one default, on the config)
    budget = next(f for f in dataclasses.fields(SessionOptions) if f.name == "lateness_budget_s")
    assert budget.default == ServerConfig().lateness_budget_s


def test_backend_names_are_one_enum() -> None:
    assert tuple(AsrBackend) == BACKENDS and AsrOptions().backend == DEFAULT_ASR_BACKEND
    assert PerceptionOptions().asr_backend == DEFAULT_ASR_BACKEND
    assert _options(_subparser("transcribe"))["backend"].default == DEFAULT_ASR_BACKEND
    assert model_dir_problem("vosk", None) and model_dir_problem("pocketsphinx", "/m") is not None
    assert model_dir_problem("faster_whisper", None) is None and model_dir_problem("vosk", "/m") is None


# ---------------------------------------------------------------- docs


_UNITS = {"s": 1.0, "ms": 1.0, "h": 3600.0, "MiB": 1024.0 * 1024.0, "KiB": 1024.0}
#: Options whose table says what their default does rather than its value.
_DOCS_DESCRIBED = {"max_connections", "perception_threads"}


def _doc_value(text: str) -> Any:
    """A table's default as a value: ``10 s`` → 10.0, ``4 MiB`` → 4194304.0, ``off`` → None."""
    text = re.sub(r"\(.*?\)", "", text).strip().strip("`")
    if text in ("off", "none"):
        return None
    if text == "all":
        return ()
    m = re.fullmatch(r"([0-9][0-9 ]*(?:\.[0-9]+)?)\s*([A-Za-z]*)", text)
    if m is None:
        return text
    number, unit = float(m.group(1).replace(" ", "")), m.group(2)
    return number * _UNITS.get(unit, 1.0)


def _doc_rows(path: Path) -> list[tuple[list[str], list[str]]]:
    rows = []
    in_table = False
    for line in path.read_text(encoding="utf-8").splitlines():
        if line.startswith("| option | default |"):
            in_table = True
            continue
        if not line.startswith("|"):
            in_table = False
        if not in_table or line.startswith("|---"):
            continue
        cells = [c.strip() for c in line.strip("|").split("|")]
        names = [n for part in cells[0].split(" / ") for n in re.findall(r"^`([a-z_0-9]+)`$", part.strip())]
        if names:
            rows.append((names, [d.strip() for d in cells[1].split(" / ")]))
    return rows


@pytest.mark.parametrize("doc", ["server.md", "viewer.md"])
def test_the_docs_option_tables_give_the_configs_defaults(doc: str) -> None:
    rows = _doc_rows(ROOT / "docs" / doc)
    assert len(rows) >= 9
    known = set(ServerConfig.option_names())
    for names, defaults in rows:
        assert set(names) <= known, names
        if len(defaults) == 1 and len(names) > 1:
            defaults = defaults * len(names)
        assert len(defaults) == len(names), names
        for name, text in zip(names, defaults, strict=True):
            if name in _DOCS_DESCRIBED:
                continue
            want = ServerConfig.option_default(name)
            got = _doc_value(text)
            if want is False and got is None:  # a switch: off
                continue
            if isinstance(want, bool):
                assert got == ("on" if want else "off"), name
            elif isinstance(want, (int, float)) and not isinstance(got, str):
                assert got == pytest.approx(float(want)), (name, text)
            else:
                assert got == want, (name, text)


# ---------------------------------------------------------------- the client


def test_the_clients_defaults_are_the_servers() -> None:
    server = ServerConfig()
    target = next(a for a in client_cli.build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    for name, parser in target.choices.items():
        actions = _options(parser)
        if "target" in actions:
            assert actions["target"].default == server.address, name
    assert ConnectOptions().max_message_bytes == server.max_message_bytes
    admin_timeout = inspect.signature(ModelAdminClient).parameters["timeout_s"].default
    admin = next(a for a in _subparser("models")._actions if isinstance(a, argparse._SubParsersAction))
    assert admin.choices
    for name, parser in admin.choices.items():  # helpcue models ACTION talks to helpcue serve
        models = _options(parser)
        assert models["target"].default == server.address, name
        assert models["timeout_s"].default == admin_timeout, name
    for feed in (sources.wav_audio, sources.video_audio, sources.microphone_audio):
        assert inspect.signature(feed).parameters["chunk_s"].default == ScoreOptions().audio_chunk_s
    # "the server's default max_input_gap_s" (a recording starting this late is shifted)
    assert server.max_input_gap_s == client_cli._LATE_START_S
