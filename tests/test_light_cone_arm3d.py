"""The light-cone study's 3D arm grows over sittings: per-pack analysed files (studies/light_cone/run.py).

One small real 3D LAMMPS pack stands for a pack of the arm; the study's functions analyse it into its
committed per-pack file, read the files back, and decide rules R6 and R7 only on a complete arm.
"""
import json

import numpy as np
import pytest

from helpers import study_script


def _study():
    return study_script("light_cone", "run")


@pytest.fixture(scope="module")
def pack3d():
    from nullstress.packing.pour import PourParams, pour
    return pour(PourParams(dim=3, grains=150, width=5, sides="periodic", stiffness=1e4, seed=1))


def _spec():
    return {"size": "test", "sources": 4, "x_max": 2.0, "n_boot": 50,
            "packs3d": {"dim": 3, "stiffness": [1e4], "seed": [1, 2], "heights3d": [1.0, 2.0], "np": 1,
                        "width": 5.0}}


@pytest.mark.lammps
def test_per_pack_files_carry_the_arm_and_r6_waits_for_every_pack(pack3d, tmp_path, monkeypatch):
    R = _study()
    monkeypatch.setattr(R, "ARM3D", tmp_path / "arm3d")
    p = _spec()
    sp = {"seed": 1, "stiffness": 1e4}
    assert R.missing_3d_seeds(p) == [1, 2]
    (f,) = R.write_arm3d([(sp, pack3d), ({**sp, "stiffness": 1e3}, pack3d)], p)   # 1e3: not in the arm, skipped
    assert f.name == "seed1_kappa1e+04.json" and R.write_arm3d([(sp, pack3d)], p) == []   # written once
    d = json.loads(f.read_text())
    assert set(d["heights"]) == {"1", "2"} and d["seed"] == 1 and d["pack"]["n_grains"] == pack3d.n_grains
    for row in d["heights"].values():
        assert row["sources"] == 4 and row["sum_rule"] < 1e-9     # the floor receives the push, every source
        assert len(row["profile"]) == len(d["edges"]) - 1 and np.all(np.isfinite(row["profile"]))
    assert d["lambda"] == pytest.approx(R.rs.meanfield_lambda(pack3d.without_rattlers()[0]))
    assert R.missing_3d_seeds(p) == [2]
    # one of two packs: R6 is not decided, and the row says how many packs there are
    res = R.arm_3d(p, 0.0)
    assert res[1e4]["n_packs"] == 1 and res[1e4]["n_wanted"] == 2 and res[1e4]["seeds"] == [1]
    c = R.ring_claim(res, [1e4])
    assert c["verdict"] == "inconclusive" and "1 of 2 packs" in c["note"]
    assert d["top"] == pytest.approx(R.rs.pile_height(pack3d)) and 2.0 < d["top"] < 8.0
    (c7,) = R.ring_claims_r7(res, [1e4], c)
    assert c7["verdict"] == "inconclusive" and "1 of 2 packs" in c7["note"] and "R6" in c7["note"]
    assert [x["claim"] for x in R.ring_claims_r7(res, [1e4, 1e5])][1].startswith("§4.2 in 3D at kappa = 100000")
    # a kappa of the table with no pack at all is named too
    assert "kappa=100000: 0 of 2 packs" in R.ring_claim(res, [1e4, 1e5])["note"]
    # the complete arm (the second seed's file stands in for its pack) is decided by the rule alone
    d2 = {**d, "seed": 2}
    R.arm3d_file(2, 1e4).write_text(json.dumps(d2))
    assert R.missing_3d_seeds(p) == []
    res = R.arm_3d(p, 0.0)
    assert res[1e4]["n_packs"] == 2
    assert "not decided" not in R.ring_claim(res, [1e4])["note"]
    (c7,) = R.ring_claims_r7(res, [1e4])
    assert "not decided" not in c7["note"] and c7["packs"] == 2
    # R7 per height: the share of two identical packs has no spread, and its verdict follows its words
    tested = [e for e in res[1e4]["r7"].values() if e["outcome"] != "untestable"]
    assert tested and res[1e4]["r7"][1.0]["outcome"] == "untestable"      # h = 1 d: the smoothed ring is no ring
    for e in tested:
        assert e["share"].sem == pytest.approx(0.0, abs=1e-12) and e["threshold"] > 0
    word = R.LC.r7_verdict(R.r7_outcomes(res[1e4]))
    # two packs are fewer than claims.MIN_PACKS: a decided word is shown inconclusive, and the note says what it was
    assert c7["verdict"] == "inconclusive" and (word == "inconclusive" or c7["note"].startswith(f"{word} on 2 pack(s)"))
    # the bootstrap over packs sees two identical packs: no spread
    assert res[1e4]["rows"][2.0]["ring_index"].sem == pytest.approx(0.0, abs=1e-12)


@pytest.mark.lammps
def test_a_file_of_another_analysis_is_refused(pack3d, tmp_path, monkeypatch):
    R = _study()
    monkeypatch.setattr(R, "ARM3D", tmp_path / "arm3d")
    p = _spec()
    R.write_arm3d([({"seed": 1, "stiffness": 1e4}, pack3d)], p)
    with pytest.raises(SystemExit, match="analysed with other parameters"):
        R.arm_3d({**p, "sources": 8}, 0.0)


def test_lstar_text_gives_the_bound_when_the_cuts_do_not_bracket_it():
    """ℓ* = inf (D > 1 at every cut) is stated as a lower bound at the deepest cut, 0 as an upper bound at the
    shallowest, as the ℓ* figure draws them; a bracketed ℓ* is its estimate. Never 'inf ± nan'."""
    from nullstress.stats import Estimate
    R = _study()
    cuts = {4.0: None, 16.0: None, 30.5: None}
    assert R._lstar_text(Estimate(float("inf"), float("nan"), 6), cuts).startswith("> 30.5 d (not bracketed")
    assert R._lstar_text(Estimate(0.0, 0.0, 6), cuts).startswith("< 4 d (not bracketed")
    assert R._lstar_text(Estimate(15.67, 2.8, 6), cuts) == "= 15.67 ± 2.8 d"
    assert R._lstar_text(Estimate(15.67, 2.8, 6), cuts, unit="") == "15.67 ± 2.8"
