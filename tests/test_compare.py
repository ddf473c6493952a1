"""The main job end to end on a tiny configuration (real LAMMPS packs)."""
import json
import subprocess
import sys

import pytest

from nullstress import InputError
from nullstress.compare import CompareConfig, compare


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "report"
    cfg = CompareConfig(grains=150, width=24.0, height=6.0, seeds=(1,), sources=4, lammps_check=1, parallel=2)
    return out, compare(out, cfg, progress=False)


@pytest.mark.lammps
def test_report_files_and_table(report):
    out, s = report
    for name in ("summary.md", "summary.json", "response_profiles.png", "force_network_mu0.png",
                 "force_network_mu0.5.png"):
        assert (out / name).stat().st_size > 0, name
    assert json.loads((out / "summary.json").read_text())["table"] == json.loads(json.dumps(s["table"], default=float))
    frictionless, frictional = s["table"]
    # every pack is static, and friction leaves the pack below isostatic (hyperstatic forces, fewer contacts).
    # Windows from the contact_statistics study (quick: 2D, 300 grains, kappa = 1e4): excess per grain
    # +0.047 at mu = 0 and -0.247 at mu = 0.5, a gap of 0.29 against the 0.1 required; the README's default
    # compare run gives +0.077 and -0.250. A frictionless soft pack's excess is a few percent (overlap
    # contacts, ~ sqrt of the mean overlap), well inside 0.15.
    assert frictionless["max_residual_mg"] < 1e-5 and frictional["max_residual_mg"] < 1e-5
    assert frictional["excess_per_grain"] < frictionless["excess_per_grain"] - 0.1
    assert abs(frictionless["excess_per_grain"]) < 0.15


@pytest.mark.lammps
def test_stiffness_response_matches_lammps(report):
    _, s = report
    checks = {c["friction"]: c for c in s["lammps_checks"]}
    # about the same static state the prestressed stiffness matrix is LAMMPS's linear response, up to the
    # finite push (linearity ~ 3e-3) and the static tolerance; the README's default run measured 0.0054
    # (mu = 0) and 0.0082 (mu = 0.5), so 0.01 is that run's scale, not a derived bound
    assert checks[0.0]["stiffness_vs_lammps_rel"] < 0.01
    assert checks[0.5]["stiffness_vs_lammps_rel"] < 0.01
    assert all(c["contacts_changed"] == 0 for c in checks.values())


@pytest.mark.lammps
def test_refuses_existing_report(report):
    out, _ = report
    with pytest.raises(InputError, match="--overwrite"):
        compare(out, CompareConfig(grains=150, width=24.0, height=6.0, seeds=(1,), sources=4))
    r = subprocess.run([sys.executable, "-m", "nullstress", "compare", "--out", str(out)], capture_output=True,
                       text=True)
    assert r.returncode == 2 and "--overwrite" in r.stderr
