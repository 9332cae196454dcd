"""What ``tests/test_doc_figures.py`` checks: the registered figures of every doc, the
sections it scans for unregistered ones, and what in them is not a measurement."""

from __future__ import annotations

from doc_figures import Figure
from doc_figures_cluster import FIGURES as CLUSTER_FIGURES
from doc_figures_gaze import FIGURES as GAZE_FIGURES
from doc_figures_readme import FIGURES as README_FIGURES
from doc_figures_servers import FIGURES as SERVER_FIGURES
from doc_figures_text import FIGURES as TEXT_FIGURES

__all__ = ["FIGURES", "MEASURED_SECTIONS", "NOT_MEASURED", "NO_PROVENANCE"]

FIGURES: list[Figure] = [*TEXT_FIGURES, *SERVER_FIGURES, *GAZE_FIGURES, *README_FIGURES, *CLUSTER_FIGURES]

#: Sections of each doc holding measurements; the scan reads these ("" = before the first ``##``).
MEASURED_SECTIONS: dict[str, list[str]] = {
    # README.md's "## Evaluation" is checked against reports/evaluation.json by test_evaluate.py.
    "README.md": ["", "## Quick tour", "## The pipeline, one module per stage", "## Commands", "## Performance",
                  "## Model versions", "## Documentation", "## Licence and data"],
    "docs/calibration.md": ["## Checked"],
    "docs/deploy.md": ["## Measured"],
    "docs/gaze_real_labels.md": ["## Results", "## What it means"],
    "docs/models.md": ["## Speed"],
    "docs/scoring.md": ["## Speed"],
    "docs/server.md": ["### Fair share", "## Performance"],
    "docs/viewer.md": ["### What runs where, and what it costs"],
    "docs/simulator.md": ["", "## 6. How close it comes to the paper"],
    "docs/perception.md": ["## Vision (`helpcue.vision`)", "## Audio (`helpcue.audio`)"],
    "docs/text_model.md": ["## Models", "## Carrying to new tasks: leave one corpus out, probes, ablation",
                           "## Results of the corpus-only models (before the written set and source weights)",
                           "## Recommendation"],
}

#: Text in those sections whose figures are not measurements: definitions, limits, targets,
#: configuration, and the paper's own numbers.
NOT_MEASURED: list[tuple[str, str]] = [
    # docs/deploy.md: the benchmarks' loads, the kill's moment, the targets (configuration)
    ("docs/deploy.md", "aligned 30 Hz gaze sessions"),
    ("docs/deploy.md", "its first step over 50 ms"),
    ("docs/deploy.md", "| gaze sessions at 30 Hz, aligned |"),
    ("docs/deploy.md", "the session's estimate at 5 s)"),
    ("docs/deploy.md", "(target 2 s)"),
    # docs/server.md: the batcher's limits and the benchmarks' loads (configuration)
    ("docs/server.md", "A gaze jump of 599 s\n  (599 ticks at 1 Hz)"),
    ("docs/server.md", "of at most 1 s of audio"),
    ("docs/server.md", "one slice (≤ 1 s of audio)"),
    ("docs/server.md", "(≤ 20 s of speech)"),
    ("docs/server.md", "fusion at 1 Hz)"),
    ("docs/server.md", "in the same 33 ms once a second"),
    ("docs/server.md", "one fusion period (1 s)"),
    ("docs/server.md", "its first step over 50 ms"),
    ("docs/server.md", "| gaze sessions at 30 Hz |"),
    ("docs/server.md", "stream gaze at 30 Hz in real time"),
    ("docs/server.md", "30 fps, cancelled after 0.5 s"),
    ("docs/server.md", "the 90 MB text model"),
    ("docs/viewer.md", "the 10 % target"),  # targets
    ("docs/server.md", "victim p99 ≤ 100 ms at budget 0"),
    ("docs/server.md", "Memory stays within 50 MB of the start"),
    # sizes, limits and model arithmetic (properties of the models, not timings)
    ("docs/perception.md", "192×192 crop"),
    ("docs/perception.md", "64×64 crops"),
    ("docs/perception.md", "A time within 1 ms of"),
    ("docs/perception.md", "a side over 8192 px"),
    ("docs/perception.md", "2 × 51"),
    ("docs/perception.md", "640×480 JPEG frames"),
    ("docs/perception.md", "a 1×1 depthwise"),
    ("docs/perception.md", "within 0.2° of the converged fit"),  # test_vision_head_pose.py's bound
    ("docs/perception.md", "The target is at most 1.0× MediaPipe refine"),
    ("docs/models.md", "(90 MB)"),  # the size of the shipped file, not a benchmark
    # the tests' hand-built tracks and the bounds they assert
    ("docs/calibration.md", "+0.35 rad (camera on the robot's face, 0.12 rad above it, 0.15 rad below it)"),
    ("docs/calibration.md", "Center found within 0.05 rad"),
    ("docs/calibration.md", "within the first 10 s at a\n`y` between +0.15 and +0.45 rad (the test's bounds)"),
    ("docs/simulator.md", "gaze at 30 Hz"),  # the simulated camera rate (a parameter)
    ("docs/text_model.md", "held-out CI = 95 % bootstrap"),  # the interval's definition
    ("docs/text_model.md", "[95 % CI]"),
    ("docs/text_model.md", "a 90 MB model"),
    ("docs/text_model.md", "13 kB."),  # file sizes
    ("docs/text_model.md", "torch within 1e-5 (tested). 90 MB."),  # the size of the shipped file, not a benchmark
]

#: Results quoted although they do not record the machine, with the reason.
NO_PROVENANCE: dict[str, str] = {
    "benchmarks/results/attacks_before.json":
        "the run of benchmarks/attacks.py against the server before its protections (commit dc7cbff), which the "
        "current tree cannot repeat; it records the commit, versions, cores and load, not the CPU model",
    "benchmarks/results/text_models.json":
        "written by helpcue_export.text_report, a bundle input (editing it rebuilds the bundle); it records the "
        "data's sha256, the seed and the threshold",
}
