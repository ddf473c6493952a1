"""studies/claims.py's results writer: a partial rewrite (replace_rows) keeps every other row, the sections,
the figures and the full run's date, also for a results file written before sections were stored."""
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "studies"))
import claims as C  # noqa: E402


def _study(tmp_path):
    d = tmp_path / "demo"
    (d / "results").mkdir(parents=True)
    (d / "README.md").write_text("# demo\n\n<!-- results -->\nold\n<!-- /results -->\n\ntail\n")
    rows = [C.claim("A: first", "m", 1.0, 0.1, "e", "supported", "note a", packs=5),
            C.claim("B 3D: second", "m", None, None, "e", "inconclusive", "not run", packs=None),
            C.claim("C: third", "m", 2.0, None, "e", "not supported", kind="verification")]
    sections = "### Table\n\n| x | y |\n|---|---|\n| 1 | 2 |\n\nA paragraph."
    C.write_results(d, "demo", rows, sections, ["fig.png"], params={"size": "full"}, seconds=10.0,
                    when="2026-01-01 00:00 UTC")
    return d, rows, sections


def test_replace_rows_keeps_everything_else(tmp_path):
    d, rows, sections = _study(tmp_path)
    new = [C.claim("B 3D at k=1: second", "m", 0.5, 0.1, "e", "supported", "done", packs=6),
           C.claim("B 3D at k=2: second", "m", 0.7, 0.1, "e", "inconclusive", "", packs=6)]
    C.replace_rows(d, lambda c: c["claim"].startswith("B 3D"), new, extra_seconds=5.0, label="B 3D")
    doc = json.loads((d / "results" / "results.json").read_text())
    assert [c["claim"] for c in doc["claims"]] == ["A: first", "B 3D at k=1: second", "B 3D at k=2: second", "C: third"]
    assert doc["claims"][0] == rows[0] and doc["claims"][3] == rows[2]
    assert doc["sections"] == sections and doc["figures"] == ["fig.png"] and doc["seconds"] == 15.0
    md = (d / "results" / "results.md").read_text()
    assert "2026-01-01 00:00 UTC; rows B 3D rewritten" in md and "A paragraph." in md and "![fig.png](fig.png)" in md
    assert (d / "README.md").read_text().endswith("<!-- /results -->\n\ntail\n")


def test_replace_rows_reads_back_an_older_results_file(tmp_path):
    # a results.json written before sections and figures were stored: they come back from results.md
    d, rows, sections = _study(tmp_path)
    f = d / "results" / "results.json"
    doc = json.loads(f.read_text())
    del doc["sections"], doc["figures"]
    f.write_text(json.dumps(doc))
    C.replace_rows(d, lambda c: c["claim"].startswith("C:"), [C.claim("C: third", "m", 3.0, None, "e", "supported",
                                                                     kind="verification")])
    doc = json.loads(f.read_text())
    assert doc["sections"] == sections and doc["figures"] == ["fig.png"]
    assert [c["value"] for c in doc["claims"]] == [1.0, None, 3.0]
