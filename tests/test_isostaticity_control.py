"""studies/isostaticity's frictional negative control (README addendum): how it re-decides the exponent rows.

``run.apply_control`` is a pure function of the claim rows and the control's record; no LAMMPS here (the
control's pours are `python studies/isostaticity/frictional_control.py`).
"""
import pytest

from helpers import study_script

R = study_script("isostaticity", "run")


def rows():
    other = {"claim": "§2: a frictionless pack of rigid grains is isostatic, N_c + N_w = dM", "verdict": "supported",
             "note": "n", "rule": "r"}
    exps = [{"claim": t, "verdict": "supported", "note": "per seed b = 0.55.", "rule": "window_verdict(0.4, 0.6)"}
            for t in R.EXPONENT_ROWS]
    return [other, *exps, {**other, "claim": "§2: the forces follow from the geometry alone"}]


def control(verdict, window, b=0.2):
    return {"b": b, "b_sem": 0.03, "window_verdict_0.4_0.6": window,
            "row": {"claim": "negative control of the exponent rows", "verdict": verdict, "packs": 5}}


def test_a_rejected_control_keeps_the_verdicts_and_adds_its_row_once():
    out = R.apply_control(rows(), control("supported", "not supported"))
    assert [c["claim"] for c in out] == [rows()[0]["claim"], *R.EXPONENT_ROWS,
                                         "negative control of the exponent rows", rows()[-1]["claim"]]
    for c in out[1:3]:
        assert c["verdict"] == "supported" and c["rule"].endswith(R.CONTROL_RULE)
        assert "b = 0.2 ± 0.03, by this row's window not supported: verdict kept" in c["note"]
    # applied to rows that already carry the control's row: still one control row
    again = R.apply_control([c for c in out], control("supported", "not supported"))
    assert sum(c["claim"] == "negative control of the exponent rows" for c in again) == 1


@pytest.mark.parametrize("verdict,window", [("not supported", "supported"), ("inconclusive", "inconclusive")])
def test_a_control_the_window_does_not_reject_makes_both_rows_inconclusive(verdict, window):
    out = R.apply_control(rows(), control(verdict, window, b=0.5))
    assert [c["verdict"] for c in out if c["claim"] in R.EXPONENT_ROWS] == ["inconclusive", "inconclusive"]
    assert all("so this row is inconclusive" in c["note"] for c in out if c["claim"] in R.EXPONENT_ROWS)
    assert out[0]["verdict"] == "supported" and out[-1]["verdict"] == "supported"   # other rows untouched


def test_committed_rows_reads_the_frictional_lines_of_the_table():
    F = study_script("isostaticity", "frictional_control")
    md = ("| mu | kappa | a | b | c | d | e |\n|---|---|---|---|---|---|---|\n"
          "| 0.0 | 1000 | 0.3787 ± 0.0015 | 4.695 ± 0.0027 | 0.7844 ± 0.004 | 1.90e-02 | 0.55 |\n"
          "| 0.5 | 1e+06 | -0.332 ± 0.0035 | 3.286 ± 0.0069 | -0.6781 ± 0.0062 | 2.77e-05 | — |\n")
    assert F.committed_rows(md) == {"1e+06": ["-0.332 ± 0.0035", "3.286 ± 0.0069", "-0.6781 ± 0.0062", "2.77e-05"]}
