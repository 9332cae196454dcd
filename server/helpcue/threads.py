"""Thread settings of every numeric library helpcue loads, fixed so that no result depends
on the CPUs a process may use.

A library that sizes its thread pool from the CPU count (or the affinity mask) splits
its sums differently on a 2-core robot and an 8-core scorer, and floating-point sums in
another order differ in the last bits. That is enough to change a transcript: numpy's
OpenBLAS ran the mel-spectrogram product of faster-whisper's feature extractor on every
CPU the process could use, and the JFK clip's "Ask not! What your country ..." became
"... Like your country ..." with two cores instead of one. So every runtime gets an
explicit thread count, never one read from the machine:

=====================  ===========================================================
runtime                fixed how
=====================  ===========================================================
OpenBLAS, MKL, BLIS    1 thread: ``OPENBLAS_NUM_THREADS`` and the others set to 1
(numpy, OpenCV's own   before the libraries load (importing :mod:`helpcue` does it,
OpenBLAS)              before numpy), and threadpoolctl for a copy already loaded
OpenMP (CTranslate2's  ``OMP_NUM_THREADS=1`` (the default of every OpenMP thread);
libgomp, oneDNN)       CTranslate2 itself runs ``intra_threads = AsrOptions.cpu_threads``
                       (default 1) and ``inter_threads = 1``
onnxruntime            intra- and inter-op threads set on every session
                       (:func:`helpcue.onnx_runtime.create_session`), sequential
                       execution
OpenCV                 ``OPENCV_FOR_THREADS_NUM=1`` before it loads, and
                       ``cv2.setNumThreads(1)`` if it was loaded first
=====================  ===========================================================

Parallelism comes from sessions (the server's perception and ASR pools, sized in
``ServerConfig``), never from threads inside one model call.

What is *not* fixed: the instruction set. OpenBLAS (``OPENBLAS_CORETYPE``), CTranslate2
(``CT2_FORCE_CPU_ISA``), oneDNN and onnxruntime's MLAS pick their kernels by the CPU's
instruction set (AVX2, AVX-512, VNNI), and two kernels may round differently. helpcue
leaves that choice to the libraries (forcing the slowest common kernel would cost speed
everywhere), so estimates are identical on machines with the same instruction set and
may differ in the last bits across them; :func:`machine_fingerprint` names what was
used, a session recording stores it, and a replay on another machine says so.
"""

from __future__ import annotations

import os
import platform
import sys
from functools import lru_cache
from typing import Any

__all__ = ["NUMERIC_THREAD_ENV", "machine_fingerprint", "pin_numeric_threads", "same_kernels"]

#: Environment read by the numeric libraries when they load; each set to one thread.
NUMERIC_THREAD_ENV: dict[str, str] = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "BLIS_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
    "NUMEXPR_NUM_THREADS": "1",
    "OPENCV_FOR_THREADS_NUM": "1",
}

#: CPU flags that select different kernels in the libraries above.
_ISA_FLAGS = ("avx", "avx2", "fma", "f16c", "avx512f", "avx512bw", "avx512vl", "avx512_vnni", "avx_vnni",
              "amx_int8", "amx_bf16", "neon", "asimd", "sve")


def pin_numeric_threads() -> None:
    """Fix every numeric library's threads to one (see the module docstring). Idempotent.

    Sets the environment for libraries not yet loaded, limits the ones already loaded
    (threadpoolctl), and sets OpenCV's threads if OpenCV is loaded. Call it again after
    loading a library that brings its own thread pool (the ASR and vision loaders do).
    """
    os.environ.update(NUMERIC_THREAD_ENV)
    if any(name in sys.modules for name in ("numpy", "ctranslate2", "cv2", "scipy", "sklearn")):
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)
    cv2 = sys.modules.get("cv2")
    if cv2 is not None:
        cv2.setNumThreads(1)


@lru_cache(maxsize=1)
def _cpu_model_and_flags() -> tuple[str, tuple[str, ...]]:
    model = platform.processor() or platform.machine()
    flags: set[str] = set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "Model") and value.strip():
                    model = value.strip()
                elif key in ("flags", "Features"):
                    flags.update(value.split())
                if key == "" and flags:
                    break  # the first processor's block is enough
    except OSError:
        pass
    return model, tuple(sorted(f for f in _ISA_FLAGS if f in flags))


def machine_fingerprint() -> dict[str, Any]:
    """What decides the last bits of a result on this machine: CPU model and the
    instruction-set flags the kernels dispatch on, and the numeric libraries' versions.

    Two machines with equal ``isa`` and ``libraries`` give bit-identical estimates for the
    same inputs; the CPU model and core count are informative only.
    """
    from importlib import metadata

    model, isa = _cpu_model_and_flags()
    libraries: dict[str, str] = {}
    for dist in ("numpy", "onnxruntime", "ctranslate2", "faster-whisper", "opencv-python-headless"):
        try:
            libraries[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            continue
    return {
        "cpu_model": model,
        "machine": platform.machine(),
        "isa": list(isa),
        "cpu_count": os.cpu_count() or 0,
        "libraries": libraries,
    }


def same_kernels(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two fingerprints select the same kernels (so results are bit-identical)."""
    return bool(a.get("machine") == b.get("machine") and a.get("isa") == b.get("isa")
                and a.get("libraries") == b.get("libraries"))
