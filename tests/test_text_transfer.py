"""The written help-talk set, the probes kept apart from training, and source-balanced weights."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from helpcue.engine import NeedEngine
from helpcue_export.text_data import load_utterances, load_written
from helpcue_export.text_models import source_balanced_weights
from helpcue_export.text_transfer import load_probes


def test_probes_are_never_trained_on() -> None:
    probes = load_probes()
    assert len(probes) == 80
    assert {p.kind for p in probes} == {"fragment", "backchannel", "acknowledgement", "indirect_request"}
    assert all(p.label == (p.kind == "indirect_request") for p in probes)
    trained = {r.text for r in load_utterances()} | {w.text for w in load_written()}
    assert not {p.text for p in probes} & trained


def test_every_source_weighs_the_same_and_classes_within_it() -> None:
    rows = [r for r in load_utterances() if r.split == "train"] + load_written()
    w = source_balanced_weights(rows)
    assert w.mean() == pytest.approx(1.0)
    per_source: dict[str, float] = defaultdict(float)
    per_cell: dict[tuple[str, int], float] = defaultdict(float)
    for r, x in zip(rows, w, strict=True):
        per_source[r.source] += x
        per_cell[(r.source, r.label)] += x
    assert set(per_source) == {"msdc", "iglu", "lego", "written"}
    assert np.allclose(list(per_source.values()), len(rows) / 4)
    for (src, _label), total in per_cell.items():
        classes = sum(1 for s, _ in per_cell if s == src)
        assert total == pytest.approx(per_source[src] / classes)


def test_the_default_bundle_trains_on_the_written_set_with_source_weights(engine: NeedEngine) -> None:
    options = engine.ref.manifest["components"]["text"]["options"]
    assert options["written_data"] is True and options["weighting"] == "source_balanced"
    # what the source weights bought (docs/text_model.md): indirect requests heard as help,
    # acknowledgements and backchannels not
    p = engine.score_texts(["i'm not getting anywhere with this", "mine doesn't look like the one in the picture",
                            "thanks that helps", "uh huh yeah", "okay will do"])
    assert (p[:2] > 0.5).all() and (p[2:] < 0.5).all(), p


def test_the_written_set_is_well_formed(tmp_path: Path) -> None:
    rows = load_written()
    assert len(rows) == 197 and {r.label for r in rows} == {0, 1}
    bad = tmp_path / "w.csv"
    bad.write_text("text,label\nhelp,1\n")
    with pytest.raises(ValueError, match="expected columns text,label,kind,batch"):
        load_written(bad)
