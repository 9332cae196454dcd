"""One place that creates onnxruntime sessions: lazily imported, threads set explicitly."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from helpcue.errors import BundleError

__all__ = ["create_session"]


def create_session(path: Path, *, intra_op_threads: int = 1, inter_op_threads: int = 1) -> Any:
    """An ``onnxruntime.InferenceSession`` on the CPU for the model at ``path``.

    A missing or unreadable model is a :class:`BundleError` naming the file.
    """
    import onnxruntime as ort  # lazily: importing onnxruntime costs ~100 ms

    if not path.is_file():
        raise BundleError(f"model file not found: {path}", field=path.name)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = intra_op_threads
    opts.inter_op_num_threads = inter_op_threads
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped errors for bad graphs
        raise BundleError(f"cannot load ONNX model {path.name}: {exc}", field=path.name) from exc
