"""The shipped default bundle: the one model every user runs, byte for byte, on any machine.

Training is deterministic on one machine, but not across machines: CTranslate2,
onnxruntime (MLAS), oneDNN and OpenBLAS pick their kernels by the CPU's instruction set
(AVX2, AVX-512, VNNI), results differ in the last bits, and training turns those bits
into another model (a borderline P(help), a tree split, a threshold). onnxruntime's
kernels cannot be held to one family, so no build recipe alone can promise the same
bundle everywhere. Instead the default bundle is built once, by a developer, and
committed: ``models/default/1/`` holds its ``manifest.json``, ``bundle.sha256`` (its
digest, :func:`helpcue.bundle.bundle_digest`), ``fusion.onnx`` and the DS1 it was trained
on. Its one large file, ``text.onnx`` (90 MB: the MiniLM encoder with the trained head),
is not committed: set-up assembles it from the registry package's encoder weights and
the head weights the manifest holds (:func:`helpcue_export.text_minilm.assemble_minilm`,
which copies weights into a traced graph and computes nothing that depends on the CPU),
with ``tokenizer.json`` from the same package, and checks both against the manifest's
sha256 and the whole bundle against the committed digest (:func:`ensure_default_bundle`).

Developers who change what the bundle is trained from rebuild it here and commit it,
with the saved reports made from it (``docs/training.md``)::

    python -m helpcue_export.default_bundle rebuild    # retrain models/default/1 from the current sources
    python -m helpcue_export.default_bundle check      # rebuild in a temporary folder and compare (minutes)
    python -m helpcue_export.default_bundle ensure     # what set-up runs: assemble and verify

``check`` gives the same digest on the machine the bundle was built on (and on any with
the same kernels); elsewhere it says which files differ, which is why the bundle ships.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import logging
import os
import platform
import shutil
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from helpcue.bundle import (
    DIGEST_FILE,
    MANIFEST,
    bundle_digest,
    default_models_dir,
    file_sha256,
    read_digest_file,
    read_manifest,
)
from helpcue.errors import BundleError

__all__ = ["ASSEMBLED_FILES", "KERNEL_ENV", "SHIPPED", "check_reproducible", "ensure_default_bundle",
           "rebuild_default", "stale_reason"]

logger = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[2]
#: The committed default bundle.
SHIPPED = REPO / "models" / "default" / "1"
#: Files of the default bundle that set-up makes from registry packages (not committed).
ASSEMBLED_FILES = ("text.onnx", "tokenizer.json")
#: The kernel families the numeric libraries can be held to, as ``check --kernels avx2``
#: sets them (onnxruntime's MLAS has no such switch).
KERNEL_ENV: dict[str, dict[str, str]] = {
    "native": {},
    "avx2": {"CT2_FORCE_CPU_ISA": "AVX2", "ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2",
             "OPENBLAS_CORETYPE": "Haswell", "NPY_DISABLE_CPU_FEATURES": "AVX512F AVX512_SKX AVX512_CLX "
             "AVX512_CNL AVX512_ICL AVX512_SPR"},
    "generic": {"CT2_FORCE_CPU_ISA": "GENERIC", "ATEN_CPU_CAPABILITY": "default", "ONEDNN_MAX_CPU_ISA": "SSE41",
                "OPENBLAS_CORETYPE": "Prescott"},
}


def _committed_files(folder: Path) -> list[Path]:
    skip = set(ASSEMBLED_FILES)
    return sorted(p for p in folder.rglob("*") if p.is_file() and p.relative_to(folder).parts[0] not in skip)


def stale_reason(folder: Path = SHIPPED) -> str | None:
    """Why the bundle in ``folder`` is not the one the current sources would train
    (None: it is): the digest of its inputs (``training.inputs_sha256``) differs."""
    from helpcue_export.build_bundle import BuildSpec, inputs_sha256

    manifest = read_manifest(folder, verify=False).manifest
    want = inputs_sha256(BuildSpec(version=1))
    got = manifest.get("training", {}).get("inputs_sha256")
    if got == want:
        return None
    return (f"models/default/1 was trained from other sources or data (inputs_sha256 {str(got)[:12]}…, the "
            f"current sources give {want[:12]}…): rebuild it with python -m helpcue_export.default_bundle rebuild "
            "and commit it with the reports made from it")


def _assemble(folder: Path, manifest: dict[str, Any]) -> None:
    """Make the missing or differing :data:`ASSEMBLED_FILES` of ``folder``."""
    files = manifest["files"]
    if all((folder / f).is_file() and file_sha256(folder / f) == files[f] for f in ASSEMBLED_FILES):
        return
    # Imported only to assemble: it loads torch (seconds), which a check of files already
    # made (set-up's second run, the tests' fixture) does not need.
    from helpcue_export.text_minilm import assemble_minilm
    text = manifest["components"]["text"]
    head = text.get("options", {}).get("head_weights")
    if text.get("kind") != "minilm" or head is None:
        raise BundleError("the default bundle's manifest holds no MiniLM head to assemble text.onnx from",
                          field="manifest.components.text.options.head_weights")
    logger.info("assembling %s from the registry's encoder and the manifest's head", ", ".join(ASSEMBLED_FILES))
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        assemble_minilm(head, Path(tmp))
        for f in ASSEMBLED_FILES:
            got = file_sha256(Path(tmp) / f)
            if got != files[f]:
                raise BundleError(
                    f"assembled {f} has sha256 {got}, the manifest says {files[f]}: the encoder export differs "
                    "from the one the bundle was built with (is torch the locked release? requirements/lock.txt)",
                    field=f"manifest.files.{f}")
            os.replace(Path(tmp) / f, folder / f)


def _verify(folder: Path) -> str:
    """Every file's sha256 and the committed digest; returns the digest."""
    ref = read_manifest(folder)
    digest, recorded = bundle_digest(ref.manifest), read_digest_file(folder)
    if recorded != digest:
        raise BundleError(f"the default bundle's digest is {digest}, {DIGEST_FILE} says {recorded}", field=DIGEST_FILE)
    return digest


def ensure_default_bundle(models_dir: Path | None = None) -> Path:
    """``default`` version 1 under ``models_dir`` (default: the repository's), complete and
    verified: the committed files copied there when it is another folder, the assembled
    files made, every sha256 and the digest checked. A bundle trained from other sources
    than the current ones is still the one served; that is logged (:func:`stale_reason`)."""
    root = models_dir or default_models_dir()
    folder = root / "default" / "1"
    root.mkdir(parents=True, exist_ok=True)
    with (root / ".default-build.lock").open("w") as lock:  # one at a time (set-up racing a test run)
        fcntl.flock(lock, fcntl.LOCK_EX)
        if folder.resolve() != SHIPPED.resolve():
            for src in _committed_files(SHIPPED):
                dest = folder / src.relative_to(SHIPPED)
                if not dest.is_file() or file_sha256(dest) != file_sha256(src):
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(src, dest)
        manifest = dict(read_manifest(folder, verify=False).manifest)
        _assemble(folder, manifest)
        digest = _verify(folder)
    reason = stale_reason(folder)
    if reason:
        logger.warning("%s", reason)
    logger.info("default bundle %s: sha256 %s", folder, digest)
    return folder


def rebuild_default() -> Path:
    """Retrain ``models/default/1`` from the current sources (replacing it) and write its digest."""
    from helpcue_export.build_bundle import BuildSpec, build_bundle

    return build_bundle(BuildSpec(version=1), SHIPPED.parents[1])


def check_reproducible(kernels: str = "native") -> dict[str, Any]:
    """Rebuild the default bundle in a temporary folder (under the :data:`KERNEL_ENV`
    setting ``kernels``, in a child process) and compare it with the shipped one: the two
    digests and the files that differ."""
    import subprocess

    with tempfile.TemporaryDirectory() as tmp:
        env = os.environ | KERNEL_ENV[kernels]
        code = ("import sys; from pathlib import Path; from helpcue_export.build_bundle import BuildSpec, build_bundle;"
                "build_bundle(BuildSpec(version=1), Path(sys.argv[1]))")
        subprocess.run([sys.executable, "-c", code, tmp], env=env, check=True)
        built = Path(tmp) / "default" / "1"
        shipped_m = read_manifest(SHIPPED, verify=False).manifest
        built_m = read_manifest(built, verify=False).manifest
        differ = sorted(str(p.relative_to(built)) for p in built.rglob("*") if p.is_file()
                        and (not (SHIPPED / p.relative_to(built)).is_file()
                             or file_sha256(p) != file_sha256(SHIPPED / p.relative_to(built))))
    return {"kernels": kernels, "env": KERNEL_ENV[kernels], "machine": platform.machine(),
            "shipped_digest": bundle_digest(shipped_m), "rebuilt_digest": bundle_digest(built_m),
            "identical": bundle_digest(shipped_m) == bundle_digest(built_m),
            "threshold": {"shipped": shipped_m["engine"]["fusion"]["threshold"],
                          "rebuilt": built_m["engine"]["fusion"]["threshold"]},
            "files_that_differ": [f for f in differ if f != MANIFEST]}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m helpcue_export.default_bundle", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="action", required=True)
    sub.add_parser("ensure", help="assemble and verify models/default/1 (what set-up runs)")
    sub.add_parser("rebuild", help="retrain models/default/1 from the current sources")
    check = sub.add_parser("check", help="rebuild in a temporary folder and compare with the shipped bundle")
    check.add_argument("--kernels", choices=sorted(KERNEL_ENV), default="native",
                       help="hold the numeric libraries to one kernel family where they allow it")
    check.add_argument("--out", type=Path, default=None, help="also write the comparison here (JSON)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        if args.action == "ensure":
            print(ensure_default_bundle())
        elif args.action == "rebuild":
            print(rebuild_default())
        else:
            report = check_reproducible(args.kernels)
            text = json.dumps(report, indent=2, sort_keys=True)
            print(text)
            if args.out is not None:
                args.out.write_text(text + "\n", encoding="utf-8")
            return 0 if report["identical"] else 1
    except BundleError as exc:
        print(f"default_bundle: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
