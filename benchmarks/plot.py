"""Stacked-bar PNG of the per-stage latency breakdown, one panel per variant (like the paper's figure).

Each bar is one configuration: its stages' p50 stacked (the time the stages take one after the other),
with a black tick at the median frame wall time (what a frame costs the run once stages overlap).
Needs matplotlib (the `plot` extra); `write_plot` returns None without it.
"""

from __future__ import annotations

from pathlib import Path

SEGMENTS = (  # (legend label, stages summed into it, colour)
    ("read + preprocess", ("read", "camera_preprocess", "radar_preprocess"), "#9e9e9e"),
    ("camera backbone", ("camera_backbone",), "#1f77b4"),
    ("radar encoder", ("radar_encoder",), "#2ca02c"),
    ("fusion decoder", ("fusion_decoder",), "#ff7f0e"),
    ("postprocess + write", ("postprocess", "write"), "#7f3f98"),
)


def write_plot(doc: dict, path: str | Path) -> Path | None:
    """Writes the breakdown PNG; None (nothing written) when matplotlib is missing or there are no rows."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    rows = doc["rows"]
    variants = list(dict.fromkeys(r["variant"] for r in rows))
    if not variants:
        return None
    fig, axes = plt.subplots(
        len(variants),
        1,
        figsize=(10, 1.6 + 0.5 * len(rows) + 0.5 * len(variants)),
        squeeze=False,
        gridspec_kw={"height_ratios": [sum(r["variant"] == v for r in rows) for v in variants]},
    )
    for ax, v in zip(axes[:, 0], variants):
        _panel(ax, [r for r in rows if r["variant"] == v], v)
    handles, names = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", fontsize=8, ncol=len(names), frameon=False)
    m = doc["meta"]
    fig.suptitle(
        f"SpaRC per-stage latency (p50), {m['machine']['cpu']['model']}, {m['machine']['cores']} cores",
        fontsize=10,
    )
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    path = Path(path)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _panel(ax, rows: list[dict], variant: str) -> None:
    labels = [f"{r['backend']} {r['precision']} {r['schedule']}" for r in rows]
    y = list(range(len(rows)))
    left = [0.0] * len(rows)
    for name, stages, colour in SEGMENTS:
        widths = [sum(r["stages"][s]["p50"] for s in stages if s in r["stages"]) / 1e3 for r in rows]
        ax.barh(y, widths, left=left, color=colour, label=name, height=0.6)
        left = [a + b for a, b in zip(left, widths)]
    walls = [r["frame_wall"]["p50"] / 1e3 for r in rows]
    ax.scatter(walls, y, marker="|", s=300, color="black", label="frame wall", zorder=3)
    ax.set_yticks(y, labels, fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("seconds per frame")
    ax.set_title(variant, fontsize=9, loc="left")
    ax.grid(axis="x", alpha=0.3)
