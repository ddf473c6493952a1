"""The claims tables of the README against the committed study results (studies/claims.py).

No LAMMPS here: these tests read the committed ``studies/*/results/results.json`` and the README.
"""
import json
import math
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "studies"))
import claims as C  # noqa: E402

README = ROOT / "README.md"


def _between(text, start, end):
    assert start in text and end in text, f"README.md lacks {start} ... {end}"
    return text.split(start, 1)[1].split(end, 1)[0]


def test_readme_claims_section_is_the_committed_results():
    """The README's claims section is exactly what ``python studies/claims.py --readme`` makes of the
    committed results: regenerate it after every study run."""
    section = _between(README.read_text(), "<!-- claims -->", "<!-- /claims -->").strip()
    assert section == C.tables(C.collect()).strip(), (
        "README.md claims section differs from the committed results: run `python studies/claims.py --readme README.md`")


def test_readme_prose_states_no_numbers_outside_the_tables():
    """Numbers in the README prose around the claims tables and the compare paragraph come from committed
    results only through the generated tables; the prose itself quotes none (no decimals, no percentages)."""
    text = README.read_text()
    claims_prose = _between(text, "## The paper's claims, measured", "<!-- claims -->")
    compare_prose = _between(text, "The first writes `compare-report/`", "Nothing needs to be set")
    for name, prose in (("claims", claims_prose), ("compare", compare_prose)):
        hits = re.findall(r"\d+\.\d+|\d+\s?%|\d+(?:\.\d+)?\s?F\b", prose)
        assert not hits, f"README {name} prose states numbers {hits}: generate them from a results file or remove them"


@pytest.mark.parametrize("value, error, lo, hi, expected", [
    (0.5, 0.01, 0.4, 0.6, "supported"),           # value ± 3 err = [0.47, 0.53] inside
    (0.5, 0.05, 0.4, 0.6, "inconclusive"),        # [0.35, 0.65] straddles both edges
    (0.8485, 0.08, 0.9009, 1.6731, "inconclusive"),  # outside the window, interval reaches it
    (0.8485, 0.01, 0.9009, 1.6731, "not supported"),  # outside and the interval too
    (0.8485, 10.0, 0.9009, 1.6731, "inconclusive"),   # a huge error never makes an outside value pass
    (0.5, None, 0.4, 0.6, "inconclusive"),        # one pack: no error over packs, no verdict
    (float("nan"), 0.1, 0.4, 0.6, "inconclusive"),
    (-0.2, 0.05, -math.inf, 0.0, "supported"),    # one-sided window
    (0.1, 0.01, -math.inf, 0.0, "not supported"),
])
def test_window_verdict_closed_forms(value, error, lo, hi, expected):
    assert C.window_verdict(value, error, lo, hi) == expected


def test_window_verdict_never_passes_a_value_outside_the_window():
    for err in (1e-6, 0.01, 0.1, 1.0, 100.0):
        assert C.window_verdict(1.5, err, 0.0, 1.0) != "supported"
        assert C.window_verdict(-0.5, err, 0.0, 1.0) != "supported"


def test_every_row_is_filed_and_decided_claims_rest_on_three_packs():
    """Every committed row has a kind and a known verdict; a claim decided either way (supported or not)
    rests on at least 3 independent packs, and says where its expected value comes from."""
    docs = C.collect()
    assert docs, "no committed results found under studies/*/results/"
    for d in docs:
        assert d.get("size") in ("quick", "full"), f"{d['study']}: size {d.get('size')!r}"
        for c in d["claims"]:
            assert c["verdict"] in C.VERDICTS, (d["study"], c["claim"])
            assert c.get("kind", "claim") in C.KINDS, (d["study"], c["claim"])
            if c.get("kind", "claim") == "claim" and c["verdict"] in ("supported", "not supported", "partly"):
                assert c.get("packs") is not None and c["packs"] >= 3, (
                    f"{d['study']}: {c['claim'][:70]!r} is decided on {c.get('packs')} packs (need >= 3)")
                assert c.get("source"), f"{d['study']}: {c['claim'][:70]!r} gives no source for its expected value"
                assert c["error"] is not None, f"{d['study']}: {c['claim'][:70]!r} has no error over packs"


def test_superseded_rows_keep_their_numbers_and_point_to_a_study():
    raw = {p.parent.parent.name: json.loads(p.read_text()) for p in (ROOT / "studies").glob("*/results/results.json")}
    for d in C.collect():
        for c in d["claims"]:
            if c["verdict"] == "superseded":
                assert c.get("superseded_by"), c["claim"]
                orig = next(o for o in raw[d["study"]]["claims"] if o["claim"] == c["claim"])
                assert orig["value"] == c["value"] and orig["error"] == c["error"]


def test_a_stale_superseded_entry_is_an_error(tmp_path):
    bad = tmp_path / "superseded.toml"
    bad.write_text('[[row]]\nstudy = "lattices"\nclaim = "no such claim"\nverdict = "inconclusive"\n')
    docs = [{"study": "lattices", "size": "quick", "claims": [C.claim("a claim", "m", 1.0, None, "1", "supported")]}]
    with pytest.raises(SystemExit, match="matches no row"):
        C.apply_superseded(docs, bad)


def test_claim_rejects_unknown_verdicts_and_kinds():
    with pytest.raises(ValueError, match="expected one of"):
        C.claim("c", "m", 1.0, None, "1", "probably")
    with pytest.raises(ValueError, match="expected one of"):
        C.claim("c", "m", 1.0, None, "1", "supported", kind="opinion")


def test_campaign_jobs_that_runs_nothing_writes_nothing(tmp_path):
    """``campaign_jobs(run=False)`` (what the study scripts' cost and status queries call) of a campaign never
    run returns no jobs and leaves the study's folder as it was: no results/ folder, toml or workspace (it used
    to write the spec and initialise an empty workspace, so a query with another timeout made one)."""
    params = {"dim": 2, "grains": 30, "seed": [1, 2]}
    assert C.campaign_jobs(tmp_path, "query", params, run=False) == []
    assert C.campaign_seconds(tmp_path, "query", params) == 0.0
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("value, error, expected", [
    (0.33684, None, "0.3368"), (0.33684, float("nan"), "0.3368"), (0.33684, 0.0123, "0.3368 ± 0.012"),
    (float("nan"), 0.1, "n/a"), (float("inf"), float("nan"), "n/a"), (None, None, "n/a")])
def test_fmt_shows_no_nan_error_and_no_infinite_value(value, error, expected):
    """One pack has no error bar: the value stands alone (never '± nan'); a value that is not a number is 'n/a'."""
    assert C.fmt(value, error) == expected
