"""The pouring table as a figure, drawn from its JSON: what a reader sees at a glance that the numbers hide.

    python -m benchmarks.figures                      # results/pouring_success.json -> results/pouring_success.png
    python -m benchmarks.figures --json results/pouring_seen.json results/pouring_unseen.json \
        results/pouring_novel_probe.json results/pouring_narrow.json --out results/pouring.png   # the README's

One pair of panels per table (a scene), stacked. Left: each row's success rate with its 95 % Wilson interval, one
marker per target motion. Right: the paired difference to pose-only and to oracle masks over all motions, with its
95 % interval; a filled marker is significant at 5 % (McNemar's exact test). matplotlib is an optional extra
(``pip install -e ".[plot]"``); without it this module says so in one line and draws nothing.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from benchmarks.report import RESULTS

MOTION_MARKERS = {"static": "o", "linear": "s", "random": "^"}


def pouring_figure(data: dict | list[dict], path: Path) -> Path:
    """Draw the table of ``data`` (a ``benchmarks.pouring_success`` JSON, or several: one pair of panels each) to
    ``path`` (PNG)."""
    try:
        import matplotlib
    except ImportError as exc:
        raise RuntimeError("the figure needs matplotlib: pip install -e '.[plot]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tables = data if isinstance(data, list) else [data]
    heights = [0.5 * len(t["table"]) + 1.2 for t in tables]
    fig, axes = plt.subplots(len(tables), 2, figsize=(12, sum(heights) + 0.4), squeeze=False,
                             gridspec_kw={"width_ratios": [1.1, 1], "height_ratios": heights})
    ends = [100 * abs(c[end]) for t in tables for by_ref in t.get("paired", {}).values() for c in
            (v["all"] for v in by_ref.values()) for end in ("ci_low", "ci_high")]
    reach = min(100, 25 * (int(max(ends, default=0) // 25) + 1))  # every interval, in steps of 25 points
    for k, ((left, right), table) in enumerate(zip(axes, tables)):
        _draw_table(table, left, right, reach, legends=k == 0)
    fig.tight_layout()
    fig.savefig(path, dpi=100, metadata={"Software": None})  # no version stamp: the same JSON, the same file
    plt.close(fig)
    return path


def _draw_table(data: dict, left, right, reach: float, legends: bool = True) -> None:
    """One table's two panels: success rates (``left``) and paired differences within ±``reach`` points (``right``),
    sharing the rows; the legends above the panels (``legends``: the first table's only, when tables stack)."""
    from benchmarks.pouring_success import METHODS, REFERENCES
    from pourit_gym.registration import MOTION_LABELS

    table, paired = data["table"], data.get("paired", {})
    rows = list(table)
    y = {m: len(rows) - 1 - i for i, m in enumerate(rows)}
    motions = data.get("motions") or list(next(iter(table.values())))
    for k, motion in enumerate(motions):
        dy = (k - (len(motions) - 1) / 2) * 0.22
        ys = [y[m] + dy for m in rows]
        rate = [100 * table[m][motion]["success_rate"] for m in rows]
        low = [r - 100 * table[m][motion]["ci_low"] for r, m in zip(rate, rows)]
        high = [100 * table[m][motion]["ci_high"] - r for r, m in zip(rate, rows)]
        left.errorbar(rate, ys, xerr=[low, high], fmt=MOTION_MARKERS.get(motion, "o"), capsize=2, ms=5,
                      label=MOTION_LABELS.get(motion, motion))
    labels = [METHODS[m].label if m in METHODS else m for m in rows]
    for ax in (left, right):
        ax.set_yticks([y[m] for m in rows], labels if ax is left else [], fontsize=8)
        ax.set_ylim(-0.6, len(rows) - 0.4)
        ax.grid(axis="x", alpha=0.3)
    left.set_xlim(0, 100)
    left.set_xlabel("success rate, % (95 % Wilson interval)", fontsize=8)
    for k, ref in enumerate(REFERENCES):
        dy = (k - 0.5) * 0.25
        pts = [(m, paired[m][ref]["all"]) for m in rows if ref in paired.get(m, {})]
        for m, c in pts:
            d = 100 * c["difference"]
            right.errorbar([d], [y[m] + dy], xerr=[[d - 100 * c["ci_low"]], [100 * c["ci_high"] - d]],
                           fmt="o", color=f"C{k}", capsize=2, ms=5, mfc=f"C{k}" if c["significant"] else "white")
        right.plot([], [], "o", color=f"C{k}", label=f"vs {METHODS[ref].label}" if ref in METHODS else ref)
    right.axvline(0, color="0.4", lw=0.8)
    right.set_xlim(-reach, reach)
    right.set_xlabel("paired difference, points (95 % interval; filled: p < 0.05)", fontsize=8)
    if legends:
        for ax in (left, right):
            ax.legend(fontsize=7, loc="lower center", bbox_to_anchor=(0.5, 1.08), ncol=3, frameon=False)
    n, seed = data["episodes"], data["seed"]
    left.set_title(f"scene {data.get('scene', 'seen')}: {n} episodes a cell (seeds {seed}–{seed + n - 1})",
                   fontsize=9, loc="left")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", type=Path, nargs="+", default=[RESULTS / "pouring_success.json"],
                        help="the tables' JSON, one pair of panels each, in this order")
    parser.add_argument("--out", type=Path, default=None, help="the PNG (default: beside the first JSON)")
    args = parser.parse_args(argv)
    try:
        data = [json.loads(path.read_text()) for path in args.json]
        out = pouring_figure(data, args.out or args.json[0].with_suffix(".png"))
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        print(f"benchmarks.figures: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
