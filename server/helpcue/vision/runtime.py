"""onnxruntime sessions for the perception models, and runs on fixed buffers."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from helpcue.errors import BundleError
from helpcue.onnx_runtime import create_session

__all__ = ["BoundRun", "load_manifest", "perception_session"]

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
    """A CPU ``InferenceSession`` for a perception model (:func:`helpcue.onnx_runtime.create_session`)."""
    return create_session(path, field="vision.models_dir", intra_op_threads=intra_op_threads,
                          inter_op_threads=inter_op_threads)


class BoundRun:
    """A session run on fixed buffers: the input array is read in place, outputs are reused.

    Each call to :meth:`run` reads :attr:`input` as it is then (fill it in place) and
    writes the outputs into the same float32 arrays every time, so the caller must copy
    what it keeps before the next run. It saves the per-call allocation and conversion
    of ``InferenceSession.run``; the results are identical.
    """

    def __init__(self, session: Any, input_array: np.ndarray, model_name: str) -> None:
        if input_array.dtype != np.float32 or not input_array.flags.c_contiguous:
            raise ValueError("the bound input must be a C-contiguous float32 array")
        self._session = session
        self.input = input_array
        self._binding = session.io_binding()
        self._binding.bind_cpu_input(session.get_inputs()[0].name, input_array)
        self.outputs: list[np.ndarray] = []
        for out in session.get_outputs():
            dims = [input_array.shape[0] if k == 0 and not isinstance(d, int) else d for k, d in enumerate(out.shape)]
            if not all(isinstance(d, int) for d in dims):
                raise BundleError(f"{model_name}: output {out.name} has a dynamic shape {out.shape}",
                                  field="vision.models_dir")
            arr = np.empty(dims, np.float32)
            self._binding.bind_output(out.name, "cpu", 0, np.float32, arr.shape, arr.ctypes.data)
            self.outputs.append(arr)

    def run(self) -> list[np.ndarray]:
        """Run the model on :attr:`input`; the outputs in the session's order."""
        self._session.run_with_iobinding(self._binding)
        return self.outputs
