"""The one place that creates onnxruntime sessions: lazily imported, threads set explicitly.

Its callers: the fusion forest (:mod:`helpcue.fusion`), the text models
(:mod:`helpcue.text`), the speech detector (:mod:`helpcue.audio.vad`) and the face models
(:mod:`helpcue.vision.runtime`). No other module imports onnxruntime (an import-linter
contract in pyproject.toml, checked by tests/test_layers.py).

Every session runs on the CPU with ``intra_op_threads`` and ``inter_op_threads`` given by
the caller (default 1, never read from the machine) and sequential execution, so a
model's output does not depend on the CPUs the process may use (see
:mod:`helpcue.threads`). All graph optimisations are on (onnxruntime's default).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from helpcue.errors import BundleError

__all__ = ["create_session"]


def create_session(
    model: Path | bytes,
    *,
    field: str,
    intra_op_threads: int = 1,
    inter_op_threads: int = 1,
    memory_arena: bool = True,
) -> Any:
    """An ``onnxruntime.InferenceSession`` on the CPU for a model file or serialised model.

    A missing file or a graph onnxruntime refuses is a :class:`BundleError` on ``field``.
    ``memory_arena=False`` suits small models run one window at a time (the VAD).
    """
    import onnxruntime as ort  # lazily: importing onnxruntime costs ~100 ms

    if isinstance(model, Path) and not model.is_file():
        raise BundleError(f"model file not found: {model}", field=field)
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = intra_op_threads
    opts.inter_op_num_threads = inter_op_threads
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.enable_cpu_mem_arena = memory_arena
    opts.log_severity_level = 3
    source = str(model) if isinstance(model, Path) else model
    name = model.name if isinstance(model, Path) else "(in memory)"
    try:
        return ort.InferenceSession(source, sess_options=opts, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own untyped errors for bad graphs
        raise BundleError(f"cannot load ONNX model {name}: {exc}", field=field) from exc
