"""The regeneration command (tools/regenerate.py, records.toml) and the README numbers checked against the records.

* every record in records.toml is well formed, its outputs are in the repository and its command exists;
* regenerating a record stamps its outputs with the command, the code version and the machine;
* the README text between ``<!-- record: PATH#POINTER | FORMAT -->`` and ``<!-- /record -->`` is what the records
  give (``python tools/regenerate.py --readme`` refills it), so a README number cannot drift from its record.
"""

import importlib.util
import json
import shlex
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("regenerate", REPO / "tools" / "regenerate.py")
regen = importlib.util.module_from_spec(_spec)
sys.modules["regenerate"] = regen
_spec.loader.exec_module(regen)


def test_records_are_well_formed_and_present():
    from skinoptics.cli import build_parser

    commands = set(build_parser()._subparsers._group_actions[0].choices)
    records = regen.load_records()
    assert len(records) >= 10
    for rec in records:
        for out in rec["outputs"]:
            assert (REPO / out).exists(), f"records.toml {rec['name']}: output {out} is not in the repository"
        argv = shlex.split(rec["command"])
        if argv[0] == "python":
            assert (REPO / argv[1]).is_file(), f"records.toml {rec['name']}: {argv[1]} does not exist"
        else:
            assert argv[0] == "skinoptics" and argv[1] in commands, f"records.toml {rec['name']}: {rec['command']}"


def test_bad_records_are_refused_with_the_key(tmp_path):
    bad = tmp_path / "records.toml"
    bad.write_text('[[record]]\nname = "x"\ncommand = "true"\noutputs = ["a"]\n')
    with pytest.raises(regen.RecordError, match="minutes"):
        regen.load_records(bad)
    bad.write_text('[[record]]\nname = "x"\ncommand = "true"\noutputs = ["a"]\nminutes = 1\n' * 2)
    with pytest.raises(regen.RecordError, match="duplicate name 'x'"):
        regen.load_records(bad)
    bad.write_text('[[record]]\nname = "x"\ncommand = "true"\noutputs = ["a"]\nminutes = 1\nminute = 2\n')
    with pytest.raises(regen.RecordError, match="unknown key 'minute'"):
        regen.load_records(bad)


def test_regenerate_stamps_provenance(tmp_path):
    code = (
        "import json, pathlib; p = pathlib.Path('out'); p.mkdir(exist_ok=True); "
        "(p / 'r.json').write_text(json.dumps({'x': 1.5})); (p / 'r.md').write_text('# r\\n\\nx = 1.5\\n')"
    )
    rec = dict(name="demo", command=f'{shlex.quote(sys.executable)} -c "{code}"', outputs=["out"], minutes=0.1)
    for _ in range(2):  # twice: the Markdown stamp is replaced, not appended again
        assert regen.regenerate(rec, root=tmp_path) == 0
    data = json.loads((tmp_path / "out" / "r.json").read_text())
    assert data["x"] == 1.5 and data["provenance"]["command"] == rec["command"]
    assert data["provenance"]["machine"]["cpu"] and data["provenance"]["code_version"]
    md = (tmp_path / "out" / "r.md").read_text()
    assert md.startswith("# r\n\nx = 1.5\n") and md.count("<!-- provenance:") == 1 and "--only demo" in md
    listing = json.loads((tmp_path / "records" / "demo.json").read_text())
    assert set(listing["outputs"]) == {"out/r.json", "out/r.md"} and listing["seconds"] >= 0


def test_failed_command_stamps_nothing(tmp_path):
    rec = dict(
        name="broken",
        command=f"{shlex.quote(sys.executable)} -c 'raise SystemExit(3)'",
        outputs=["x.json"],
        minutes=0.1,
    )
    assert regen.regenerate(rec, root=tmp_path) == 3
    assert not (tmp_path / "records").exists()


def _doc(tmp_path):
    (tmp_path / "r.json").write_text(
        json.dumps({"best": "b/2", "rows": [{"config": "a", "de": 1.25}, {"config": "b/2", "de": 0.5}], "frac": 0.0264})
    )
    (tmp_path / "t.csv").write_text("depth,method,de\n25.8,km,0.61\n85.8,km,1.29\n")


def test_readme_markers_fill_and_detect_drift(tmp_path):
    _doc(tmp_path)
    text = (
        "median <!-- record: r.json#/frac | {pct:.1f} % -->9 %<!-- /record -->, best "
        "<!-- record: r.json#/rows/[config=@/best]/de | {v:.2f} -->?<!-- /record -->, second row "
        "<!-- record: r.json#/rows/0/de -->1.25<!-- /record -->, csv "
        "<!-- record: t.csv#/[depth=85.8,method=km]/de -->1.29<!-- /record -->"
    )
    got = regen.readme_values(text, tmp_path)
    assert [new for _, _, new in got] == ["2.6 %", "0.50", "1.25", "1.29"]
    assert [old == new for _, old, new in got] == [False, False, True, True]
    filled = regen.fill_readme(text, tmp_path)
    assert all(old == new for _, old, new in regen.readme_values(filled, tmp_path))
    assert "median <!-- record: r.json#/frac | {pct:.1f} % -->2.6 %<!-- /record -->" in filled
    assert regen.fill_readme(filled, tmp_path) == filled


@pytest.mark.parametrize(
    "ref, msg",
    [
        ("r.json#/nope", "key 'nope' not found"),
        ("q.json#/frac", "does not exist"),
        ("r.json#/rows/[config=z]/de", "no element matches"),
        ("r.json#/rows/7", "index '7'"),
        ("r.json", "PATH#POINTER"),
    ],
)
def test_bad_markers_name_the_line(tmp_path, ref, msg):
    _doc(tmp_path)
    with pytest.raises(regen.RecordError, match=msg) as e:
        regen.readme_values(f"line one\n<!-- record: {ref} -->x<!-- /record -->", tmp_path)
    assert "README.md:2" in str(e.value)


@pytest.mark.parametrize("page", regen.marked_pages(), ids=lambda p: p.relative_to(REPO).as_posix())
def test_readme_numbers_match_their_records(page):
    name = page.relative_to(REPO).as_posix()
    values = regen.readme_values(page.read_text(), name=name)
    bad = [(ref, old, new) for ref, old, new in values if old != new]
    assert not bad, f"{name} numbers differ from their records (python tools/regenerate.py --readme):\n" + "\n".join(
        f"  {ref}: page {old!r}, record {new!r}" for ref, old, new in bad
    )


def test_moved_results_keep_their_markers():
    # the README's results moved to docs/results/: the numbers held to records there are still checked
    pages = [p for p in regen.marked_pages() if p.parent.name == "results"]
    assert pages and sum(len(regen.readme_values(p.read_text())) for p in pages) >= 39


def test_stamped_outputs_unchanged_since_regeneration():
    # records/NAME.json holds the sha256 of every output as tools/regenerate.py left it: an output edited (or
    # regenerated some other way) afterwards no longer carries its provenance honestly
    import hashlib

    names = {r["name"] for r in regen.load_records()}
    for listing in sorted((REPO / "records").glob("*.json")):
        data = json.loads(listing.read_text())
        assert data["name"] in names, f"{listing.name}: no record {data['name']!r} in records.toml"
        for rel, digest in data["outputs"].items():
            f = REPO / rel
            assert f.is_file() and hashlib.sha256(f.read_bytes()).hexdigest() == digest, (
                f"{rel} changed after `python tools/regenerate.py --only {data['name']}` stamped it: "
                "regenerate it through the tool"
            )
