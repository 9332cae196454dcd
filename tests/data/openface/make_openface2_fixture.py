"""Write ``openface2_multi.csv``: a small file in OpenFace 2.x FaceLandmarkVidMulti layout.

The values are made up (two faces, 20 frames at 30 fps) but the layout is OpenFace
2.2's: its full header (714 columns), ", " separators, its number formats, several rows
per frame with ``face_id``, and ``success`` = 0 rows whose gaze cells hold garbage.
Run ``python tests/data/openface/make_openface2_fixture.py`` to regenerate it.
"""

from __future__ import annotations

import math
from pathlib import Path

AUS_R = ["01", "02", "04", "05", "06", "07", "09", "10", "12", "14", "15", "17", "20", "23", "25", "26", "45"]
AUS_C = ["01", "02", "04", "05", "06", "07", "09", "10", "12", "14", "15", "17", "20", "23", "25", "26", "28", "45"]


def header() -> list[str]:
    cols = ["frame", "face_id", "timestamp", "confidence", "success"]
    cols += [f"gaze_{e}_{a}" for e in (0, 1) for a in "xyz"] + ["gaze_angle_x", "gaze_angle_y"]
    cols += [f"eye_lmk_{c}_{i}" for c in ("x", "y", "X", "Y", "Z") for i in range(56)]
    cols += ["pose_Tx", "pose_Ty", "pose_Tz", "pose_Rx", "pose_Ry", "pose_Rz"]
    cols += [f"{c}_{i}" for c in ("x", "y", "X", "Y", "Z") for i in range(68)]
    cols += ["p_scale", "p_rx", "p_ry", "p_rz", "p_tx", "p_ty"] + [f"p_{i}" for i in range(34)]
    cols += [f"AU{a}_r" for a in AUS_R] + [f"AU{a}_c" for a in AUS_C]
    return cols


def row(frame: int, face: int, success: bool, ax: float, ay: float, rx: float, ry: float, rz: float) -> list[str]:
    t = f"{(frame - 1) / 30:.3f}"
    if not success:
        n_rest = len(header()) - 5
        rest = ["0"] * n_rest
        rest[6] = "-nan(ind)"  # gaze_angle_x of a failed frame: garbage, as on some builds
        return [str(frame), str(face), t, "0.03", "0", *rest]
    # unit gaze vectors of both eyes whose mean gives (ax, ay), as OpenFace computes them
    g = (math.tan(ax), math.tan(ay), -1.0)
    norm = math.sqrt(sum(v * v for v in g))
    g0 = [g[0] / norm + 0.01, g[1] / norm, g[2] / norm]
    g1 = [g[0] / norm - 0.01, g[1] / norm, g[2] / norm]
    vals = [str(frame), str(face), t, "0.98", "1"]
    vals += [f"{v:.6g}" for v in g0 + g1] + [f"{ax:.3f}", f"{ay:.3f}"]
    vals += [f"{300 + i * 0.5:.1f}" for i in range(56 * 5)]
    vals += ["12.3", "40.1", "520.7", f"{rx:.3f}", f"{ry:.3f}", f"{rz:.3f}"]
    vals += [f"{200 + i * 0.25:.1f}" for i in range(68 * 5)]
    vals += ["1.5", "0.1", "0.0", "0.0", "320.5", "240.5"] + ["0.000"] * 34
    vals += ["0.00"] * len(AUS_R) + ["0.00"] * len(AUS_C)
    return vals


def main() -> None:
    lines = [", ".join(header())]
    for frame in range(1, 21):
        lines.append(", ".join(row(frame, 0, frame not in (5, 6), 0.01 * frame, 0.2, 0.1, -0.05, 0.02)))
        if frame >= 8:
            lines.append(", ".join(row(frame, 1, frame % 4 != 0, -0.3, 0.05 * frame, 0.0, 0.2, -0.01)))
    Path(__file__).with_name("openface2_multi.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
