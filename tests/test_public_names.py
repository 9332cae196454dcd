"""The public names of ``helpcue`` and ``helpcue_client`` are the written lists, and each
one resolves (``from helpcue import *`` works; ``helpcue.NeedEngine`` is the engine)."""

from __future__ import annotations

import importlib

import pytest

PUBLIC = {
    "helpcue": ["BackendError", "BundleError", "DrainingError", "GazeSample", "HelpcueError", "InputError",
                "LimitError", "NeedEngine", "NeedEstimate", "OrderError", "ParameterError", "ProtocolError",
                "RobotSpeech", "Utterance", "__version__"],
    "helpcue_client": ["AsyncClient", "BrokenStreamError", "CallError", "Client", "ClientError", "ConnectOptions",
                       "ModelAdminClient", "RefusedError", "ResumeTimeoutError", "ServerError", "messages", "pb"],
}


@pytest.mark.parametrize("package", sorted(PUBLIC))
def test_the_exported_names_are_the_written_list_and_resolve(package: str) -> None:
    module = importlib.import_module(package)
    assert sorted(module.__all__) == sorted(PUBLIC[package])
    for name in module.__all__:
        assert getattr(module, name) is not None, name
    namespace: dict[str, object] = {}
    exec(f"from {package} import *", namespace)  # the star import is what is tested
    assert set(PUBLIC[package]) <= set(namespace)


def test_need_engine_is_the_engine_class() -> None:
    import helpcue
    from helpcue.engine import NeedEngine

    assert helpcue.NeedEngine is NeedEngine
    with pytest.raises(AttributeError, match="no attribute 'NoSuchName'"):
        _ = helpcue.NoSuchName
