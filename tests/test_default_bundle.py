"""The default bundle is one model everywhere: shipped in models/default/1, its text model
assembled by set-up byte for byte as it was built, its digest committed, in the README and
checked by ``helpcue models validate``; the assembly and the inference give the same
results under other kernels (forced ones, and an emulated AVX2-only CPU)."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from helpcue.bundle import DIGEST_FILE, MANIFEST, bundle_digest, file_sha256, read_digest_file, read_manifest
from helpcue.scoring.metrics import KERNEL_DRIFT
from helpcue_export.default_bundle import ASSEMBLED_FILES, KERNEL_ENV, SHIPPED, ensure_default_bundle, stale_reason

REPO = Path(__file__).resolve().parents[1]
HELPCUE = [sys.executable, "-m", "helpcue.cli"]


def _committed_digest() -> str:
    digest = read_digest_file(SHIPPED)
    assert digest is not None, f"{SHIPPED / DIGEST_FILE} is missing"
    return digest


def test_a_fresh_models_folder_gets_the_shipped_bundle_byte_for_byte(tmp_path: Path) -> None:
    """What set-up does on a clean clone: the committed files copied, the text model
    assembled from the registry's encoder and the manifest's head; every file is the one
    the bundle was built with and the digest is the committed one."""
    folder = ensure_default_bundle(tmp_path / "models")
    shipped = read_manifest(SHIPPED, verify=False).manifest
    for name, digest in shipped["files"].items():
        assert file_sha256(folder / name) == digest, name
    assert bundle_digest(read_manifest(folder).manifest) == _committed_digest()
    assert read_digest_file(folder) == _committed_digest()


def test_the_repository_bundle_is_the_shipped_one(default_bundle_dir: Path) -> None:
    assert bundle_digest(read_manifest(default_bundle_dir).manifest) == _committed_digest()


def test_the_readme_names_the_shipped_bundle() -> None:
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    assert f"`sha256:{_committed_digest()}`" in readme
    threshold = read_manifest(SHIPPED, verify=False).params.fusion.threshold
    assert re.search(rf"threshold[^.\n]*\*\*{threshold:g}\*\*", readme), threshold


def test_the_shipped_bundle_is_built_from_the_current_sources() -> None:
    """A change to what the bundle is trained from (sources, data, frozen sessions) must
    come with the bundle rebuilt from it (python -m helpcue_export.default_bundle rebuild)."""
    assert stale_reason() is None


def test_only_the_assembled_files_are_left_out_of_git() -> None:
    tracked = subprocess.run(["git", "ls-files", "models/default/1"], cwd=REPO, capture_output=True, text=True,
                             check=True).stdout.split()
    names = {Path(p).relative_to("models/default/1").parts[0] for p in tracked}
    assert {MANIFEST, DIGEST_FILE, "fusion.onnx", "ds1"} <= names
    assert not names & set(ASSEMBLED_FILES)


_ASSEMBLE = """
import sys
from pathlib import Path
from helpcue.bundle import file_sha256, read_manifest
from helpcue_export.text_minilm import assemble_minilm
m = read_manifest(Path(sys.argv[1]), verify=False).manifest
out = Path(sys.argv[2])
assemble_minilm(m["components"]["text"]["options"]["head_weights"], out)
print(file_sha256(out / "text.onnx"), file_sha256(out / "tokenizer.json"))
"""


def _assembled_under(prefix: list[str], env: dict[str, str], out: Path) -> list[str]:
    out.mkdir()
    proc = subprocess.run([*prefix, sys.executable, "-c", _ASSEMBLE, str(SHIPPED), str(out)], env=os.environ | env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc.stdout.split()


@pytest.mark.parametrize("kernels", ["generic", "avx2"])
def test_the_text_model_assembles_the_same_under_forced_kernels(tmp_path: Path, kernels: str) -> None:
    """torch, oneDNN and OpenBLAS held to another kernel family (KERNEL_ENV) give the same
    text.onnx: the assembly copies weights and computes nothing that depends on them."""
    files = read_manifest(SHIPPED, verify=False).manifest["files"]
    assert _assembled_under([], KERNEL_ENV[kernels], tmp_path / "out") == [files["text.onnx"], files["tokenizer.json"]]


_QEMU = shutil.which("qemu-x86_64")
_CPU = "Haswell"  # AVX2 and FMA, no AVX-512: the kernel family the README's figures must also hold on


@pytest.mark.slow
@pytest.mark.skipif(_QEMU is None or os.uname().machine != "x86_64",
                    reason="needs qemu-user on x86-64 (scripts/setup installs it)")
def test_an_avx2_only_cpu_assembles_the_same_text_model(tmp_path: Path) -> None:
    """Under an emulated Haswell (qemu-user: AVX2, no AVX-512) torch and onnxruntime pick
    their AVX2 kernels; the assembled text model is byte-identical."""
    assert _QEMU is not None
    files = read_manifest(SHIPPED, verify=False).manifest["files"]
    got = _assembled_under([_QEMU, "-cpu", _CPU], {}, tmp_path / "out")
    assert got == [files["text.onnx"], files["tokenizer.json"]]


_INFER = """
import json, sys
from pathlib import Path
import numpy as np
from helpcue.engine import NeedEngine
from helpcue.inputs import GazeSample, Utterance
e = NeedEngine.load(Path(sys.argv[1]))
g = e.ref.manifest["golden"]
s = e.new_session()
for i in range(900):
    s.push_gaze(GazeSample(t_s=i / 30, gaze_angle_x=0.05 * np.sin(i / 40), gaze_angle_y=0.3 + 0.2 * np.cos(i / 55)))
s.push_utterance(Utterance(4.0, 5.5, "wait which piece goes on top here"))
s.push_utterance(Utterance(14.0, 15.0, "ok got it thanks"))
ests = s.finish()
print(json.dumps({"text": e.text.predict(g["texts"]).tolist(),
                  "fusion": e.fusion.predict(np.asarray(g["fusion_windows"], np.float32)).p_need.tolist(),
                  "p_need": [x.p_need for x in ests], "cpu_avx512": bool(
                      np._core._multiarray_umath.__cpu_features__.get("AVX512F"))}))
"""


def _infer(prefix: list[str], folder: Path) -> dict[str, Any]:
    proc = subprocess.run([*prefix, sys.executable, "-c", _INFER, str(folder)], capture_output=True, text=True,
                          timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out: dict[str, Any] = json.loads(proc.stdout)
    return out


@pytest.mark.slow
@pytest.mark.skipif(_QEMU is None or os.uname().machine != "x86_64",
                    reason="needs qemu-user on x86-64 (scripts/setup installs it)")
def test_an_avx2_only_cpu_gives_the_same_estimates(default_bundle_dir: Path) -> None:
    """The shipped bundle's text model, fusion and a whole session's estimates under an
    emulated AVX2-only CPU agree with this machine's within KERNEL_DRIFT, the drift the
    saved figures' tolerances allow for (helpcue.scoring.metrics.flip_bounds)."""
    assert _QEMU is not None
    native = _infer([], default_bundle_dir)
    avx2 = _infer([_QEMU, "-cpu", _CPU], default_bundle_dir)
    assert avx2.pop("cpu_avx512") is False  # the emulated CPU really hides AVX-512
    native.pop("cpu_avx512")
    for key in native:
        assert len(native[key]) == len(avx2[key]) > 0, key
        drift = float(np.max(np.abs(np.asarray(native[key]) - np.asarray(avx2[key]))))
        assert drift <= KERNEL_DRIFT, (key, drift)


def test_validate_refuses_a_manifest_changed_after_the_build(tmp_path: Path, default_bundle_dir: Path) -> None:
    folder = tmp_path / "default" / "1"
    shutil.copytree(default_bundle_dir, folder, copy_function=_link_or_copy)
    ok = subprocess.run([*HELPCUE, "models", "validate", "--local", "--path", str(folder)], capture_output=True,
                        text=True, timeout=600)
    assert ok.returncode == 0, ok.stdout + ok.stderr
    assert f"ok  digest         sha256 {_committed_digest()}, as {DIGEST_FILE} records" in ok.stdout
    manifest = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    manifest["metrics"]["headline"]["fusion_f1"] = 0.99  # a better figure than the build measured
    (folder / MANIFEST).unlink()  # a hard link to the shipped file: replace it, never write through
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    bad = subprocess.run([*HELPCUE, "models", "validate", "--local", "--path", str(folder)], capture_output=True,
                         text=True, timeout=600)
    assert bad.returncode == 1
    assert "invalid:" in bad.stdout and DIGEST_FILE in bad.stdout and "changed after the build" in bad.stdout


def _link_or_copy(src: str, dst: str) -> None:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def test_the_digest_leaves_out_only_wall_clock_fields() -> None:
    manifest = dict(read_manifest(SHIPPED, verify=False).manifest)
    timed = json.loads(json.dumps(manifest))
    timed["training"]["build_seconds"] = 12345.6
    assert bundle_digest(timed) == bundle_digest(manifest)
    changed = json.loads(json.dumps(manifest))
    changed["engine"]["fusion"]["threshold"] += 0.01
    assert bundle_digest(changed) != bundle_digest(manifest)
