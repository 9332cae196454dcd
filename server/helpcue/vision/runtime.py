"""onnxruntime sessions for the perception models (lazily imported, threads explicit)."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

from helpcue.errors import BundleError

__all__ = ["load_manifest", "perception_session"]

log = logging.getLogger(__name__)


def load_manifest(models_dir: Path) -> dict[str, Any]:
    """The export step's ``manifest.json``; a clear :class:`BundleError` when it is missing."""
    path = models_dir / "manifest.json"
    if not path.is_file():
        raise BundleError(
            f"no perception models in {models_dir}: run `python -m helpcue_export.setup_models` "
            "(or scripts/setup) first",
            field="vision.models_dir",
        )
    try:
        data: dict[str, Any] = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise BundleError(f"unreadable manifest {path}: {exc}", field="vision.models_dir") from exc
    return data


def perception_session(path: Path, *, intra_op_threads: int, inter_op_threads: int) -> Any:
    """A CPU ``InferenceSession`` for ``path`` with all graph optimisations on."""
    import onnxruntime as ort  # lazily: importing onnxruntime is slow

    if not path.is_file():
        raise BundleError(f"model file not found: {path}", field="vision.models_dir")
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = intra_op_threads
    opts.inter_op_num_threads = inter_op_threads
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped errors for bad graphs
        raise BundleError(f"cannot load ONNX model {path.name}: {exc}", field="vision.models_dir") from exc
