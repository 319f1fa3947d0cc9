"""The README's and docs' tables are what ``python -m benchmarks.report`` renders from the committed results: no
number typed by hand, none stale; and no file points at a specification or a folder outside the repository."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import pytest

from benchmarks import report

ROOT = report.ROOT


def test_every_table_block_equals_what_its_json_renders():
    assert report.stale_blocks(report.documents()) == []


def test_every_table_is_shown_somewhere_and_every_block_names_a_table():
    names = [m["name"] for path in report.documents() for m in report.MARKER.finditer(path.read_text())]
    assert set(names) == set(report.TABLES)
    for path in report.documents():  # an opening marker without its closing one would go unrendered
        text = path.read_text()
        assert text.count("<!-- table: ") == text.count("<!-- /table -->"), path


def test_a_number_typed_into_a_table_is_caught(tmp_path):
    readme = tmp_path / "README.md"
    text = (ROOT / "README.md").read_text()
    block = next(m for m in report.MARKER.finditer(text) if m["name"] == "pouring-seen")
    typed = re.sub(r"\d+\.\d", "99.9", block["body"], count=1)
    assert typed != block["body"]
    readme.write_text(text.replace(block["body"], typed))
    assert report.stale_blocks([readme]) == [f"{readme}: table pouring-seen"]
    readme.write_text(report.rendered(readme.read_text(), "README.md"))  # what the command does: render it again
    assert report.stale_blocks([readme]) == []


def test_a_missing_or_corrupt_result_names_the_file(tmp_path):
    with pytest.raises(ValueError, match=r"sim_speed\.json, which is missing"):
        report.render("sim-speed", tmp_path)
    (tmp_path / "sim_speed.json").write_text("{not json")
    with pytest.raises(ValueError, match=r"sim_speed\.json is not valid JSON"):
        report.render("sim-speed", tmp_path)
    (tmp_path / "sim_speed.json").write_text(json.dumps({"rows": [{}]}))
    with pytest.raises(ValueError, match="lacks what the table needs"):
        report.render("sim-speed", tmp_path)
    with pytest.raises(ValueError, match="unknown table 'magic'"):
        report.render("magic")


def test_check_exits_1_on_a_stale_table_and_rendering_mends_it(tmp_path, capsys):
    shutil.copytree(ROOT / "results", tmp_path / "results")
    (tmp_path / "docs").mkdir()
    text = (ROOT / "README.md").read_text()
    (tmp_path / "README.md").write_text(text.replace("<!-- /table -->", "typed by hand\n<!-- /table -->", 1))
    assert report.main(["--check"], root=tmp_path) == 1
    assert "out of date: README.md: table" in capsys.readouterr().err
    assert report.main([], root=tmp_path) == 0
    assert report.main(["--check"], root=tmp_path) == 0 and (tmp_path / "README.md").read_text() == text


OUTSIDE = re.compile(r"SPEC\.md|SPEC §|\bSPEC\b|\.\./shared|\.\./\.library")


def test_no_file_refers_to_a_specification_or_a_folder_outside_the_repository():
    tracked = subprocess.run(["git", "ls-files"], capture_output=True, text=True, cwd=ROOT).stdout.split()
    if not tracked:
        pytest.skip("not a git checkout")
    offences = []
    for name in tracked:
        path = ROOT / name
        if path.suffix not in (".py", ".md", ".json", ".toml", ".txt", ".cfg") or not path.is_file():
            continue
        for i, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if OUTSIDE.search(line) and path != Path(__file__).resolve():
                offences.append(f"{name}:{i}: {line.strip()[:80]}")
    assert offences == []


def test_every_image_the_readme_and_docs_show_is_in_the_repository():
    for path in report.documents():
        for target in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", path.read_text()):
            assert (path.parent / target).is_file(), f"{path.name} shows {target}, which is missing"
