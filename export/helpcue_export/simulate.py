"""Simulated Lego-building sessions with per-second need labels (synthetic training data).

No public data set has gaze + speech + need labels, so the fusion model is trained and
evaluated on sessions drawn from this documented generative model (``docs/simulator.md``),
whose parameters come from the paper's study where it reports them (21 participants,
7 ± 4.2 min each, 146.2 min of which 74.3 min with some level of need, 4 of 21 never
spoke) and are our stated assumptions elsewhere (:class:`SimulatorParams`).

Per participant:

1. random effects: struggle (more and longer need), talkativeness (or never speaks),
   estimator gaze bias, glance rate, speaking rate, head roll;
2. a session duration (lognormal, stratified across the cohort so that n participants
   reproduce the mean and spread);
3. a semi-Markov need-level process over (Flow, 0, 1, 2, 3) in whole seconds, which
   gives the labels; participants who never speak never reach level 3 (by the paper's
   definition level 3 is a verbal request);
4. speech (:mod:`helpcue_export.simulate_speech`) and gaze at camera rate
   (:mod:`helpcue_export.simulate_gaze`).

Run ``python -m helpcue_export.simulate --n 21 --seed 1 --out DIR`` to write recording
folders (``docs/recordings.md``).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import math
import statistics
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from helpcue.inputs import GazeSample, RobotSpeech, Utterance
from helpcue.recordings.folders import Recording, write_recording_dir
from helpcue.recordings.labels import LEVELS, NEED_LEVELS, LabelSpan

from helpcue_export.scenarios import CLOSERS_CSV, closers_sha256, load_closers
from helpcue_export.simulate_conversation import plan_conversation
from helpcue_export.simulate_gaze import simulate_gaze
from helpcue_export.simulate_params import N_LEVELS, SPEAKING_SCENARIOS, SimulatorParams
from helpcue_export.simulate_speech import UtteranceBank, load_utterance_bank, plan_speech

__all__ = ["DEFAULT_UTTERANCES_CSV", "SimulatorParams", "main", "simulate_participants", "summarize"]

logger = logging.getLogger(__name__)

#: The labelled utterance set of the repository.
DEFAULT_UTTERANCES_CSV = Path(__file__).resolve().parents[2] / "data" / "text" / "utterances.csv"
_FLOW, _LEVEL_2, _LEVEL_3 = 0, 3, 4  # indices into LEVELS


def _jump_matrix(p: SimulatorParams, struggle: float, speaks: bool) -> npt.NDArray[np.float64]:
    m = np.array(p.level_jumps, dtype=np.float64)
    m[1:, _FLOW] *= math.exp(-p.struggle_exit_coef * struggle)
    if not speaks:  # level 3 is a verbal request: silent participants stay at level 2 instead
        m[:, _LEVEL_2] += m[:, _LEVEL_3]
        m[:, _LEVEL_3] = 0.0
        m[_LEVEL_3] = m[_LEVEL_2]  # unreachable; keeps the rows stochastic
    m /= m.sum(axis=1, keepdims=True)
    return m


def _level_spans(
    duration_s: int, struggle: float, speaks: bool, p: SimulatorParams, rng: np.random.Generator
) -> list[tuple[int, int, int]]:
    """Whole-second spans (start_s, end_s, level index) covering [0, duration_s)."""
    jumps = _jump_matrix(p, struggle, speaks)
    scale = np.full(N_LEVELS, math.exp(p.struggle_need_coef * struggle))
    scale[_FLOW] = math.exp(-p.struggle_flow_coef * struggle)
    start_p = np.array(p.level_start, dtype=np.float64)
    if not speaks:
        start_p[_LEVEL_2] += start_p[_LEVEL_3]
        start_p[_LEVEL_3] = 0.0
    lv = int(rng.choice(N_LEVELS, p=start_p / start_p.sum()))
    spans: list[tuple[int, int, int]] = []
    t = 0
    while t < duration_s:
        d = p.level_median_s[lv] * scale[lv] * math.exp(p.level_log_sd[lv] * rng.standard_normal())
        if lv == _LEVEL_3:
            d = max(d, p.level3_min_s)
        end = min(duration_s, t + max(1, round(d)))
        if spans and spans[-1][2] == lv:  # a self-jump (silent participants' 2 -> 2) extends the span
            spans[-1] = (spans[-1][0], end, lv)
        else:
            spans.append((t, end, lv))
        t = end
        lv = int(rng.choice(N_LEVELS, p=jumps[lv]))
    if speaks and p.speakers_ask_at_least_once and all(s[2] != _LEVEL_3 for s in spans):
        spans = _insert_request(spans, p, rng)
    return spans


def _insert_request(
    spans: list[tuple[int, int, int]], p: SimulatorParams, rng: np.random.Generator
) -> list[tuple[int, int, int]]:
    """Turn the end of the longest level-2 (else 1, else any) span into a level-3 span."""
    for wanted in (_LEVEL_2, _LEVEL_2 - 1, None):
        hosts = [i for i, s in enumerate(spans) if wanted is None or s[2] == wanted]
        if hosts:
            break
    i = max(hosts, key=lambda k: spans[k][1] - spans[k][0])
    a, b, lv = spans[i]
    d = p.level_median_s[_LEVEL_3] * math.exp(p.level_log_sd[_LEVEL_3] * rng.standard_normal())
    length = min(b - a, max(round(p.level3_min_s), round(d)))
    new = [(a, b - length, lv)] if b - length > a else []
    return [*spans[:i], *new, (b - length, b, _LEVEL_3), *spans[i + 1 :]]


def _per_second(spans: Sequence[tuple[float, float, int]], duration_s: int) -> npt.NDArray[np.int8]:
    """The level of each whole second (spans are in whole seconds)."""
    per_second = np.empty(duration_s, dtype=np.int8)
    for a, b, lv in spans:
        per_second[int(a):int(b)] = lv
    return per_second


def _stratified_normal(n: int, rng: np.random.Generator) -> list[float]:
    """n standard-normal scores, one from each of n equal-probability strata, shuffled.

    Stratifying makes a small cohort reproduce the distribution's mean and spread far
    more closely than n independent draws would (as a recruited study's totals are fixed).
    """
    normal = statistics.NormalDist()
    u = (rng.permutation(n) + rng.uniform(0.0, 1.0, n)) / n
    return [normal.inv_cdf(min(max(x, 1e-9), 1.0 - 1e-9)) for x in u.tolist()]


def _durations(n: int, p: SimulatorParams, rng: np.random.Generator) -> tuple[list[int], list[float]]:
    """Stratified lognormal durations (whole seconds) and their standard-normal scores."""
    sigma2 = math.log1p((p.duration_sd_s / p.duration_mean_s) ** 2)
    mu, sigma = math.log(p.duration_mean_s) - sigma2 / 2.0, math.sqrt(sigma2)
    z = _stratified_normal(n, rng)
    return [max(round(p.duration_min_s), round(math.exp(mu + sigma * zi))) for zi in z], z


def _scenarios(n: int, silent: set[int], p: SimulatorParams, rng: np.random.Generator) -> list[str]:
    """Each participant's conversation scenario: ``never_speaks`` for the silent ones, the
    speakers' by ``scenario_share`` in exact counts (largest remainder, earlier scenarios
    first on ties), in a random order."""
    speakers = [i for i in range(n) if i not in silent]
    share = np.array(p.scenario_share, dtype=np.float64)
    want = share / share.sum() * len(speakers)
    counts = np.floor(want).astype(int)
    for k in sorted(range(len(want)), key=lambda k: (-(want[k] - counts[k]), k))[: len(speakers) - int(counts.sum())]:
        counts[k] += 1
    pool = [name for name, c in zip(SPEAKING_SCENARIOS, counts.tolist(), strict=True) for _ in range(c)]
    out = ["never_speaks"] * n
    for i, k in zip(speakers, rng.permutation(len(pool)).tolist(), strict=True):
        out[i] = pool[k]
    return out


def _params_sha256(p: SimulatorParams) -> str:
    return hashlib.sha256(json.dumps(dataclasses.asdict(p), sort_keys=True).encode()).hexdigest()


def simulate_participants(
    n: int = 21,
    *,
    seed: int,
    split: str = "train",
    params: SimulatorParams | None = None,
    utterances_csv: Path | None = None,
    closers_csv: Path | None = None,
) -> list[Recording]:
    """Simulate ``n`` participants' sessions, deterministically for a given ``seed``.

    Utterances are drawn only from rows of ``utterances_csv`` whose ``split`` equals
    ``split``: simulate training participants with ``split="train"`` and held-out
    participants with ``split="heldout"`` (and another seed). Each recording's
    ``metadata`` holds its random effects, the seed, the split, and hashes of the
    parameters and the utterance file. Each participant has a conversation scenario
    (``metadata["scenario"]``, :func:`_scenarios`; ``docs/simulator.md`` §3b), whose
    closers come from ``closers_csv`` (default ``data/text/closers.csv``), rows of
    ``split`` only.
    """
    if n < 1:
        raise ValueError(f"expected n >= 1 participants, got {n}")
    p = params or SimulatorParams()
    root = np.random.SeedSequence(seed)
    cohort_seq, *participant_seqs = root.spawn(n + 1)
    cohort = np.random.default_rng(cohort_seq)
    durations, dur_z = _durations(n, p, cohort)
    own_z = _stratified_normal(n, cohort)  # the part of struggle not explained by duration
    silent = set(cohort.permutation(n)[: round(n * p.never_speaker_share)].tolist())
    scenarios = _scenarios(n, silent, p, cohort)
    bank: UtteranceBank | None = None
    closers: dict[str, tuple[str, ...]] = {}
    if len(silent) < n:
        bank = load_utterance_bank(utterances_csv or DEFAULT_UTTERANCES_CSV, split)
    if any(sc not in ("sparse", "never_speaks") for sc in scenarios):
        closers = load_closers(split, closers_csv or CLOSERS_CSV)
    corr = p.struggle_duration_corr
    params_hash = _params_sha256(p)
    out: list[Recording] = []
    for i, seq in enumerate(participant_seqs):
        rng = np.random.default_rng(seq)
        speaks = i not in silent
        effects: dict[str, Any] = {
            "struggle": p.struggle_sd * (corr * dur_z[i] + math.sqrt(1.0 - corr * corr) * own_z[i]),
            "speaks": speaks,
            "talkativeness": math.exp(p.talkativeness_log_sd * rng.standard_normal()) if speaks else 0.0,
            "speaking_rate_words_per_s": max(
                1.5, p.speaking_rate_words_per_s + p.speaking_rate_sd * rng.standard_normal()
            ),
            "bias_x_rad": p.bias_sd_rad * rng.standard_normal(),
            "bias_y_rad": p.bias_sd_rad * rng.standard_normal(),
            "glance_scale": math.exp(p.glance_rate_log_sd * rng.standard_normal()),
            "roll_rad": 0.05 * rng.standard_normal(),
        }
        duration = durations[i]
        scenario = scenarios[i]
        # A calm-only participant never makes the verbal request that level 3 is.
        spans = _level_spans(duration, effects["struggle"], speaks and scenario != "calm_only", p, rng)
        if scenario in ("sparse", "never_speaks"):
            plan = plan_speech(
                spans,
                float(duration),
                speaks=speaks,
                talkativeness=effects["talkativeness"],
                rate_words_per_s=effects["speaking_rate_words_per_s"],
                bank=bank,
                params=p,
                rng=rng,
            )
            labelled: Sequence[tuple[float, float, int]] = spans
        else:
            assert bank is not None  # loaded: this participant speaks
            plan, labelled = plan_conversation(
                spans, float(duration), scenario=scenario, rate_words_per_s=effects["speaking_rate_words_per_s"],
                talkativeness=effects["talkativeness"], bank=bank, closers=closers, params=p, rng=rng)
        per_second = _per_second(labelled, duration)
        track = simulate_gaze(
            per_second,
            float(duration),
            plan.robot_looks,
            bias_xy_rad=(effects["bias_x_rad"], effects["bias_y_rad"]),
            glance_scale=effects["glance_scale"],
            roll_rad=effects["roll_rad"],
            params=p,
            rng=rng,
        )
        gaze = tuple(
            GazeSample(*row)
            for row in zip(
                track.t_s.tolist(),
                track.gaze_angle_x.tolist(),
                track.gaze_angle_y.tolist(),
                track.pose_rx.tolist(),
                track.pose_ry.tolist(),
                track.pose_rz.tolist(),
                track.confidence.tolist(),
                track.face.tolist(),
                strict=True,
            )
        )
        utterances = sorted(
            (Utterance(round(a, 3), round(b, 3), text) for a, b, text, _ in plan.user), key=lambda u: u.end_s
        )
        metadata = {
            "synthetic": True,
            "simulator": "helpcue_export.simulate",
            "seed": seed,
            "split": split,
            "participant": i,
            "effects": effects,
            "scenario": scenario,
            "utterance_kinds": [kind for *_, kind in sorted(plan.user)],
            "robot_speech_reasons": [reason for *_, reason in plan.robot],
            "params_sha256": params_hash,
            "utterances_sha256": bank.sha256 if bank else "",
            **({"closers_sha256": closers_sha256(closers_csv or CLOSERS_CSV)} if closers else {}),
        }
        out.append(
            Recording(
                name=f"sim-{split}-seed{seed}-p{i + 1:02d}",
                gaze=gaze,
                utterances=tuple(utterances),
                robot_speech=tuple(RobotSpeech(round(a, 3), round(b, 3)) for a, b, _ in plan.robot),
                labels=tuple(LabelSpan(float(a), float(b), LEVELS[lv]) for a, b, lv in labelled),
                duration_s=float(duration),
                metadata=metadata,
            )
        )
    return out


def summarize(recordings: Sequence[Recording]) -> dict[str, float]:
    """The paper's study totals for a set of recordings (compare with its Results section).

    ``avg_help`` is the paper's per-video validity measure: seconds-weighted mean level
    with Flow counted as -1.
    """
    durations = np.array([r.duration_s for r in recordings]) / 60.0
    need = flow = helped = 0.0
    avg_help: list[float] = []
    for r in recordings:
        value = 0.0
        for s in r.labels:
            d = s.end_s - s.start_s
            flow += d if s.level == "flow" else 0.0
            need += d if s.level != "flow" else 0.0
            helped += d if s.level in NEED_LEVELS else 0.0
            value += d * (-1.0 if s.level == "flow" else float(s.level))
        avg_help.append(value / r.duration_s if r.duration_s else 0.0)
    return {
        "participants": float(len(recordings)),
        "total_min": float(durations.sum()),
        "mean_min": float(durations.mean()),
        "sd_min": float(durations.std(ddof=1)) if len(recordings) > 1 else 0.0,
        "some_need_min": need / 60.0,
        "needs_help_min": helped / 60.0,
        "never_spoke": float(sum(1 for r in recordings if not r.utterances)),
        "avg_help_mean": float(np.mean(avg_help)),
        "avg_help_sd": float(np.std(avg_help, ddof=1)) if len(recordings) > 1 else 0.0,
        "avg_help_min": float(np.min(avg_help)),
        "avg_help_max": float(np.max(avg_help)),
        "utterances": float(sum(len(r.utterances) for r in recordings)),
        "gaze_samples": float(sum(len(r.gaze) for r in recordings)),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: write simulated recording folders and print their totals as JSON."""
    parser = argparse.ArgumentParser(prog="python -m helpcue_export.simulate", description=__doc__.split("\n\n")[0])
    parser.add_argument("--n", type=int, default=21, help="number of participants (default 21, as in the paper)")
    parser.add_argument("--seed", type=int, required=True, help="random seed (same seed, same sessions)")
    parser.add_argument("--split", default="train", help="utterance split to draw from: train or heldout")
    parser.add_argument(
        "--utterances", type=Path, default=None, help=f"utterance CSV (default {DEFAULT_UTTERANCES_CSV})"
    )
    parser.add_argument(
        "--out", type=Path, required=True, help="folder to write one recording folder per participant into"
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    recordings = simulate_participants(args.n, seed=args.seed, split=args.split, utterances_csv=args.utterances)
    for rec in recordings:
        write_recording_dir(rec, args.out / rec.name)
    logger.info("wrote %d recordings under %s", len(recordings), args.out)
    sys.stdout.write(json.dumps(summarize(recordings), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
