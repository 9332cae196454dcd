"""Export step: MediaPipe's face detector, face mesh and iris models as ONNX.

1. ``pip download mediapipe==0.10.21 --no-deps`` (the wheel is never installed) into
   ``.cache/mediapipe/`` and check its sha256 against :data:`WHEEL_SHA256`.
2. Read ``face_detection_short_range.tflite``, ``face_landmark.tflite``,
   ``iris_landmark.tflite`` and ``face_landmark_with_attention.tflite`` (the mesh with
   lips/eye/iris refinement, MediaPipe's ``refine_landmarks=True`` model) out of the
   wheel (Apache-2.0) and check their sha256.
3. Convert each to ONNX with :mod:`helpcue_export.tflite_to_onnx` (the attention mesh's
   three MediaPipe custom operators become ONNX subgraphs, see
   :mod:`helpcue_export.tflite_custom_ops`). Outputs helpcue never reads are dropped with
   the layers only they need (:data:`KEPT_OUTPUTS`): the iris model keeps its five iris
   points and loses the 71-point eye contour head, 11 % of its time per crop.
4. Build the canonical face (468 points, millimetres, head frame) from the converted
   mesh run on a vendored frontal photograph (see :mod:`helpcue_export.canonical_face`):
   the wheel carries no canonical face geometry file (its C++ graph loads
   ``geometry_pipeline_metadata_landmarks.binarypb`` from a path that is not packaged).
5. Write ``models/perception/manifest.json`` with every input and output sha256.

The step is idempotent: it does nothing when the manifest records the same wheel and
converter version and every output file still has its recorded hash.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import zipfile
from pathlib import Path

from helpcue.bundle import file_sha256

__all__ = ["CUSTOM_OP_MODELS", "KEPT_OUTPUTS", "MODELS", "WHEEL_SHA256", "ensure_perception_models"]

log = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
MEDIAPIPE_VERSION = "0.10.21"
WHEEL_NAME = f"mediapipe-{MEDIAPIPE_VERSION}-cp311-cp311-manylinux_2_28_x86_64.whl"
WHEEL_SHA256 = "05dc4a9e593655a79558d05d6227d31018c2537a4bd3362b51e230cf22aecfe3"
#: Bump when the converter's output changes, so existing exports are rebuilt.
CONVERTER_VERSION = 7

#: ONNX name -> (path inside the wheel, sha256 of the .tflite).
MODELS: dict[str, tuple[str, str]] = {
    "face_detection_short_range": (
        "mediapipe/modules/face_detection/face_detection_short_range.tflite",
        "bbff11cebd1eb27a1e004cae0b0e63ec8c551cbf34a4451148b4908b8db3eca8",
    ),
    "face_landmark": (
        "mediapipe/modules/face_landmark/face_landmark.tflite",
        "1055cb9d4a9ca8b8c688902a3a5194311138ba256bcc94e336d8373a5f30c814",
    ),
    "iris_landmark": (
        "mediapipe/modules/iris_landmark/iris_landmark.tflite",
        "d1744d2a09c25f501d39eba4faff47e53ecca8852c5ce19bce8eeac39357521f",
    ),
    "face_landmark_with_attention": (
        "mediapipe/modules/face_landmark/face_landmark_with_attention.tflite",
        "e06a804e0144f9929eda782122916b35d60c697c3c9344013ca2bbe76a6ce2b4",
    ),
}
#: ONNX name -> the TFLite graph outputs the export keeps (models not listed keep all).
KEPT_OUTPUTS: dict[str, tuple[str, ...]] = {"iris_landmark": ("output_iris",)}

#: Models with MediaPipe custom operators: a stock TFLite interpreter cannot run them, so
#: they are checked against numpy references of the operators and mediapipe's own runtime.
CUSTOM_OP_MODELS = frozenset({"face_landmark_with_attention"})
CANONICAL_FACE = "canonical_face.npz"


def _download_wheel(cache_dir: Path) -> Path:
    wheel = cache_dir / WHEEL_NAME
    if wheel.exists() and file_sha256(wheel) == WHEEL_SHA256:
        return wheel
    cache_dir.mkdir(parents=True, exist_ok=True)
    cmd = [
        sys.executable, "-m", "pip", "download", f"mediapipe=={MEDIAPIPE_VERSION}", "--no-deps",
        "--only-binary=:all:", "--python-version", "3.11", "--platform", "manylinux_2_28_x86_64",
        "--implementation", "cp", "-d", str(cache_dir), "-q",
    ]
    log.info("downloading %s", WHEEL_NAME)
    subprocess.run(cmd, check=True)
    got = file_sha256(wheel)
    if got != WHEEL_SHA256:
        wheel.unlink()
        raise RuntimeError(f"{WHEEL_NAME}: sha256 {got} does not match the pinned {WHEEL_SHA256}")
    return wheel


def extract_tflite(cache_dir: Path | None = None) -> dict[str, Path]:
    """Download (if needed) the pinned wheel and extract the .tflite files of :data:`MODELS`; return their paths."""
    cache_dir = cache_dir or REPO_ROOT / ".cache" / "mediapipe"
    wheel = _download_wheel(cache_dir)
    out: dict[str, Path] = {}
    with zipfile.ZipFile(wheel) as zf:
        for name, (member, sha) in MODELS.items():
            dst = cache_dir / f"{name}.tflite"
            if not dst.exists() or file_sha256(dst) != sha:
                dst.write_bytes(zf.read(member))
            got = file_sha256(dst)
            if got != sha:
                raise RuntimeError(f"{member}: sha256 {got} does not match the pinned {sha}")
            out[name] = dst
    return out


def _up_to_date(out_dir: Path) -> bool:
    manifest = out_dir / "manifest.json"
    if not manifest.exists():
        return False
    try:
        m = json.loads(manifest.read_text())
    except json.JSONDecodeError:
        return False
    if m.get("wheel_sha256") != WHEEL_SHA256 or m.get("converter_version") != CONVERTER_VERSION:
        return False
    files: dict[str, str] = m.get("outputs", {})
    names = {f"{n}.onnx" for n in MODELS} | {CANONICAL_FACE}
    if set(files) != names:
        return False
    return all((out_dir / f).exists() and file_sha256(out_dir / f) == sha for f, sha in files.items())


def ensure_perception_models(out_dir: Path | None = None, cache_dir: Path | None = None) -> Path:
    """Build ``models/perception/`` unless it is already up to date; return the folder."""
    out_dir = out_dir or REPO_ROOT / "models" / "perception"
    if _up_to_date(out_dir):
        log.info("perception models in %s are up to date", out_dir)
        return out_dir
    # Imported here: the converter needs onnx (seconds to import), which an up-to-date
    # check (set-up's second run, the tests) does not.
    from helpcue_export.tflite_to_onnx import convert_file

    out_dir.mkdir(parents=True, exist_ok=True)
    tflites = extract_tflite(cache_dir)
    for name, src in tflites.items():
        convert_file(src, out_dir / f"{name}.onnx", outputs=KEPT_OUTPUTS.get(name))
    # Imported here: the canonical face needs the converted models and the runtime package.
    from helpcue_export.canonical_face import build_canonical_face

    build_canonical_face(out_dir, out_dir / CANONICAL_FACE)
    outputs = {f"{n}.onnx": file_sha256(out_dir / f"{n}.onnx") for n in MODELS}
    outputs[CANONICAL_FACE] = file_sha256(out_dir / CANONICAL_FACE)
    manifest = {
        "source": f"mediapipe=={MEDIAPIPE_VERSION} (Apache-2.0), {WHEEL_NAME}",
        "wheel_sha256": WHEEL_SHA256,
        "converter_version": CONVERTER_VERSION,
        "inputs": {f"{n}.tflite": sha for n, (_, sha) in MODELS.items()},
        "kept_outputs": {f"{n}.onnx": list(o) for n, o in KEPT_OUTPUTS.items()},
        "outputs": outputs,
    }
    (out_dir / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    log.info("wrote perception models to %s", out_dir)
    return out_dir


if __name__ == "__main__":
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    ensure_perception_models()
