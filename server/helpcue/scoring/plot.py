"""One PNG per scored recording, readable at a glance (matplotlib, Agg backend).

Rows, sharing the time axis (top to bottom):

1. **P(need)** over time with the bundle's threshold (dashed) and the spans where the
   estimate says "needs help" shaded;
2. the three **component values** (mutual gaze, confirmatory gaze, language), 0..1;
3. **utterances**: a bar over each utterance's span with its first words, coloured by its
   P(help) (grey = low, red = high);
4. **gaze direction** as a colour band: the robot (Center) green, the task (the three
   Down directions) blues, elsewhere greys, no face white;
5. the **labels** (Flow, 0..3) as a band, when given.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from helpcue.scoring.runner import ScoreResult

__all__ = ["plot_timeline"]

DIRECTION_COLOURS: dict[str, str] = {
    "Center": "#2ca02c",
    "Down": "#1f4e9c", "DownLeft": "#4a7fd0", "DownRight": "#7fa9e6",
    "Up": "#8c8c8c", "UpLeft": "#a6a6a6", "UpRight": "#bfbfbf", "Left": "#d9a441", "Right": "#e8c37a",
    "None": "#ffffff",
}
LEVEL_COLOURS: dict[str, str] = {"flow": "#d9f0d3", "0": "#fff7bc", "1": "#fec44f", "2": "#f46d43", "3": "#a50026"}
_LEVEL_NAMES = {"flow": "Flow", "0": "0", "1": "1", "2": "2", "3": "3"}


def _runs(times: Sequence[float], values: Sequence[str], end: float) -> list[tuple[float, float, str]]:
    """Consecutive equal values as (start, width, value); each value holds until the next time."""
    out: list[tuple[float, float, str]] = []
    for i, (t, v) in enumerate(zip(times, values, strict=True)):
        t_next = times[i + 1] if i + 1 < len(times) else end
        if out and out[-1][2] == v:
            s, _w, _v = out[-1]
            out[-1] = (s, t_next - s, v)
        else:
            out.append((t, t_next - t, v))
    return out


def _direction_name(d: str) -> str:
    if d == "None":
        return "no face"
    if d == "Center":
        return "Center (robot)"
    return f"{d} (task)" if d.startswith("Down") else d


def _short(text: str, n: int = 28) -> str:
    text = " ".join(text.split())
    return text if len(text) <= n else text[: n - 1].rstrip() + "…"


def plot_timeline(result: ScoreResult, path: Path, *, caption: str = "", dpi: int = 110) -> None:
    """Render ``result`` to ``path`` (PNG); ``caption`` (the scores against the labels,
    :func:`~helpcue.scoring.outputs.write_recording`) goes under the title."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib import colormaps
    from matplotlib.patches import Patch

    ests = result.estimates
    t = [e.t_s for e in ests]
    end = max([result.duration_s, *(t[-1:] or [0.0]), *(u.end_s for u in result.utterances)])
    end = end if end > 0 else 1.0
    has_labels = bool(result.labels)
    ratios = [3.0, 2.0, 1.3, 0.55] + ([0.55] if has_labels else [])
    fig, axes = plt.subplots(len(ratios), 1, sharex=True, figsize=(14, 7.5 if has_labels else 7.0),
                             gridspec_kw={"height_ratios": ratios, "hspace": 0.12})
    ax_p, ax_c, ax_u, ax_g = axes[:4]

    # 1. P(need)
    p = [e.p_need for e in ests]
    ax_p.step(t, p, where="post", color="#d62728", lw=1.8, label="P(need)")
    ax_p.axhline(result.threshold, color="black", ls="--", lw=1.0, label=f"threshold {result.threshold:g}")
    for s, w, v in _runs(t, ["y" if e.needs_help else "n" for e in ests], end):
        if v == "y":
            ax_p.axvspan(s, s + w, color="#d62728", alpha=0.12, lw=0)
    ax_p.set_ylim(-0.02, 1.02)
    ax_p.set_ylabel("P(needs help)")
    ax_p.legend(loc="upper right", fontsize=8, framealpha=0.9)
    share = 100.0 * sum(e.needs_help for e in ests) / len(ests) if ests else 0.0
    title = (f"{result.name} — {end:.0f} s, {len(ests)} estimates, needs help {share:.0f} % of the time "
             f"(bundle {result.bundle} v{result.bundle_version})")
    if caption:
        title += f"\n{caption}"
    ax_p.set_title(title, fontsize=10, loc="left")

    # 2. components
    for name, line_colour, values in (
        ("mutual gaze", "#2ca02c", [e.mutual_gaze for e in ests]),
        ("confirmatory gaze", "#1f77b4", [e.confirmatory_gaze for e in ests]),
        ("language", "#9467bd", [e.language for e in ests]),
    ):
        ax_c.step(t, values, where="post", color=line_colour, lw=1.3, label=name)
    ax_c.axhline(0.5, color="grey", ls=":", lw=0.8)
    ax_c.set_ylim(-0.03, 1.05)
    ax_c.set_ylabel("components")
    ax_c.legend(loc="upper right", fontsize=8, ncol=3, framealpha=0.9)

    # 3. utterances
    cmap = colormaps["Reds"]
    ax_u.set_ylim(0, 3.25)
    ax_u.set_yticks([])
    ax_u.set_ylabel("speech", rotation=0, ha="right", va="center")
    # Greedy rows: a text goes in the first row where it does not run into the previous one
    # (about 210 characters fit across the axis at this font size); else only the bar shows.
    char_s = end / 210.0
    row_free = [0.0, 0.0, 0.0]
    for u in result.utterances:
        colour: Any = cmap(0.25 + 0.75 * u.p_help)
        label = f"{_short(u.text)} ({u.p_help:.2f})"
        row = next((r for r in range(3) if row_free[r] <= u.start_s), None)
        bar_row = row if row is not None else min(range(3), key=lambda r: row_free[r])
        ax_u.broken_barh([(u.start_s, max(u.end_s - u.start_s, end / 400))], (bar_row + 0.15, 0.5), color=colour)
        if row is not None:
            ax_u.text(u.start_s, row + 0.72, label, fontsize=7, va="bottom", clip_on=True)
            row_free[row] = u.start_s + (len(label) + 2) * char_s

    # 4. gaze direction band
    for s, w, v in _runs(t, [e.gaze_direction for e in ests], end):
        ax_g.broken_barh([(s, w)], (0, 1), color=DIRECTION_COLOURS.get(v, "#ff00ff"), lw=0)
    ax_g.set_yticks([])
    ax_g.set_ylabel("gaze", rotation=0, ha="right", va="center")
    seen = [d for d in DIRECTION_COLOURS if d in {e.gaze_direction for e in ests}]
    ax_u.legend(handles=[Patch(facecolor=DIRECTION_COLOURS[d], edgecolor="grey", lw=0.5, label=_direction_name(d))
                         for d in seen],
                loc="upper left", bbox_to_anchor=(1.005, 1.05), fontsize=6.5, frameon=False, title="gaze",
                title_fontsize=8, alignment="left")

    # 5. labels
    if has_labels:
        ax_l = axes[4]
        for span in result.labels:
            ax_l.broken_barh([(span.start_s, span.end_s - span.start_s)], (0, 1), color=LEVEL_COLOURS[span.level],
                             lw=0)
        ax_l.set_yticks([])
        ax_l.set_ylabel("labels", rotation=0, ha="right", va="center")
        ax_l.legend(handles=[Patch(facecolor=c, edgecolor="grey", lw=0.5, label=_LEVEL_NAMES[lv])
                             for lv, c in LEVEL_COLOURS.items()],
                    loc="lower left", bbox_to_anchor=(1.005, 0.0), fontsize=7, frameon=False,
                    title="label (need level)", title_fontsize=8, alignment="left", ncol=3, columnspacing=0.8,
                    handlelength=1.2)

    axes[-1].set_xlim(0, end)
    axes[-1].set_xlabel("time (s)" if end <= 180 else "time (min:s)")
    if end > 180:
        from matplotlib.ticker import FuncFormatter

        axes[-1].xaxis.set_major_formatter(FuncFormatter(lambda x, _pos: f"{int(x // 60)}:{int(x % 60):02d}"))
    for ax in axes:
        ax.grid(axis="x", color="#e0e0e0", lw=0.6)
    fig.subplots_adjust(left=0.07, right=0.88, top=0.91 if caption else 0.94, bottom=0.07)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
