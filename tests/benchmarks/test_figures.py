"""The pouring figure is drawn from a table's JSON (matplotlib is in the test extra)."""

import json

import pytest

from benchmarks import figures, pouring_success
from policies.statistics import wilson_interval


def _data() -> dict:
    records, table = [], {}
    for m in ("pose-only", "pourit", "oracle"):
        table[m] = {}
        for motion in ("static", "linear"):
            wins = [s % 3 != 0 or m != "pose-only" for s in range(6)]
            records += [{"method": m, "motion": motion, "seed": s, "success": w} for s, w in enumerate(wins)]
            k = sum(wins)
            lo, hi = wilson_interval(k, 6)
            table[m][motion] = {"success_rate": k / 6, "ci_low": lo, "ci_high": hi}
    return {"episodes": 6, "seed": 0, "scene": "seen", "motions": ["static", "linear"], "table": table,
            "paired": pouring_success.paired_comparisons(records)}


def test_the_figure_is_drawn_from_the_json(tmp_path):
    pytest.importorskip("matplotlib")
    path = tmp_path / "t.json"
    path.write_text(json.dumps(_data()))
    assert figures.main(["--json", str(path)]) == 0
    png = tmp_path / "t.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    first = png.read_bytes()
    assert figures.main(["--json", str(path)]) == 0 and png.read_bytes() == first  # the same JSON, the same file


def test_a_missing_json_is_one_line(tmp_path, capsys):
    assert figures.main(["--json", str(tmp_path / "none.json")]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_several_tables_stack_into_one_figure(tmp_path):
    pytest.importorskip("matplotlib")
    paths = [tmp_path / f"{name}.json" for name in ("a", "b")]
    for path in paths:
        path.write_text(json.dumps(_data()))
    out = tmp_path / "both.png"
    assert figures.main(["--json", *map(str, paths), "--out", str(out)]) == 0
    assert figures.main(["--json", str(paths[0]), "--out", str(tmp_path / "one.png")]) == 0
    from matplotlib.image import imread

    assert imread(out).shape[0] > 1.6 * imread(tmp_path / "one.png").shape[0]  # two tables, one above the other
