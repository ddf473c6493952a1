"""Campaign failure modes, each run as a user would (`nullstress campaign ...` in a subprocess): bad parameter
values and unreadable specs refused at init, a truncated job document reported and stepped over, a re-run whose
jobs have no attempts left exiting non-zero, and a metric declared undefined (λ on a support graph with loops)
listed rather than averaged. The operations are tiny Python one-liners; nothing here starts LAMMPS."""
import json
import subprocess
import sys
import textwrap

import pytest

NS = [sys.executable, "-m", "nullstress", "campaign"]

# prints the JSON summary of a job; seed 3 plays a frictional pack whose support graph has loops
SUMMARY = ("import json, sys; seed = int(sys.argv[2]); open(sys.argv[1], 'w').write('ok'); "
           "print(json.dumps({'value': float(seed), 'lambda': -4.7 if seed == 3 else 0.5, "
           "'lambda_defined': seed != 3}))")


def cli(*args, cwd=None):
    return subprocess.run(NS + list(map(str, args)), capture_output=True, text=True, timeout=300, cwd=cwd)


def spec(tmp_path, code=SUMMARY, seeds=(1, 2, 3), attempts=2, name="spec.toml"):
    script = tmp_path / "probe.py"   # a file: the spec's argv are templates, where {...} is a field
    script.write_text(code + "\n")
    p = tmp_path / name
    p.write_text(textwrap.dedent(f'''\
        [campaign]
        name = "tiny"
        operations = ["probe"]
        timeout = 60
        attempts = {attempts}

        [parameters]
        seed = {list(seeds)!r}

        [operation.probe]
        argv = ["{{python}}", "{script}", "{{out}}", "{{seed}}"]
        output = "probe.txt"
        '''))
    return p


def one_line_error(r):
    lines = r.stderr.strip().splitlines()
    return r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr


@pytest.mark.parametrize("key, value, says", [
    ("grains", -40, "grains = -40: expected a number of grains >= 1"),
    ("grains", 0, "grains = 0: expected a number of grains >= 1"),
    ("width", -6, "width = -6.0: expected a width > 0"),
    ("friction", -0.5, "friction = -0.5: expected mu >= 0"),
    ("dim", 5, "dim = 5: expected 2 or 3"),
    ("seed", -2, "seed = -2"),
])
def test_init_refuses_bad_values_before_making_anything(tmp_path, key, value, says):
    params = {"dim": 2, "grains": 60, "friction": 0.0, "seed": 1, "width": 20.0, key: value}
    p = tmp_path / "s.toml"
    p.write_text('[campaign]\nname = "v"\noperations = ["pack"]\n[parameters]\n'
                 + "".join(f"{k} = {v!r}\n" for k, v in params.items()))
    r = cli("init", p, tmp_path / "c")
    ok, err = one_line_error(r)
    assert ok, err
    assert says in r.stderr
    assert not (tmp_path / "c").exists()


def test_init_refuses_non_utf8_spec_and_a_file_as_dir(tmp_path):
    bad = tmp_path / "latin1.toml"
    bad.write_bytes(spec(tmp_path).read_bytes().replace(b'"tiny"', '"café"'.encode("latin-1")))
    r = cli("init", bad, tmp_path / "c")
    assert one_line_error(r)[0] and "not UTF-8" in r.stderr, r.stderr
    assert not (tmp_path / "c").exists()
    f = tmp_path / "afile"
    f.write_text("mine")
    r = cli("init", spec(tmp_path), f)
    assert one_line_error(r)[0] and "is a file" in r.stderr, r.stderr
    assert f.read_text() == "mine"


def test_truncated_job_document_is_reported_and_the_others_go_on(tmp_path):
    assert cli("init", spec(tmp_path), tmp_path / "c").returncode == 0
    r = cli("run", tmp_path / "c", "--no-progress")
    assert r.returncode == 0, r.stderr
    docs = sorted((tmp_path / "c" / "workspace").glob("*/signac_job_document.json"))
    assert len(docs) == 3
    broken = docs[0]
    job_id = broken.parent.name
    broken.write_text(broken.read_text()[:25])                 # a write cut short
    (broken.parent / "probe.txt").unlink()                      # so that `run` has work it must not do
    for cmd in ("status", "report", "run"):
        r = cli(cmd, tmp_path / "c", "--json") if cmd != "run" else cli("run", tmp_path / "c", "--no-progress")
        assert "Traceback" not in r.stderr and "JSONDecodeError" not in r.stderr, (cmd, r.stderr)
        assert r.returncode == 1 if cmd == "run" else r.returncode in (0, 1), (cmd, r.returncode, r.stderr)
        assert job_id in r.stdout + r.stderr, (cmd, r.stdout, r.stderr)
    st = json.loads(cli("status", tmp_path / "c", "--json").stdout)
    assert (st["done"], st["failed"]) == (2, 1)
    bad = [j for j in st["job_states"] if j["id"] == job_id][0]
    assert bad["state"] == "failed" and "not valid JSON" in bad["detail"]
    assert not (broken.parent / "probe.txt").exists()           # the broken job was not run again
    rep = json.loads(cli("report", tmp_path / "c", "--json").stdout)
    assert rep["done"] == 2 and [j["id"] for j in rep["failed_jobs"]] == [job_id]


def test_rerun_with_no_attempts_left_exits_nonzero(tmp_path):
    failing = "import sys; sys.exit(3)"
    assert cli("init", spec(tmp_path, code=failing, seeds=(1,), attempts=1), tmp_path / "c").returncode == 0
    first = cli("run", tmp_path / "c", "--no-progress")
    again = cli("run", tmp_path / "c", "--no-progress")
    assert first.returncode == 1 and again.returncode == 1, (first.stderr, again.stderr)
    st = json.loads(cli("status", tmp_path / "c", "--json").stdout)
    assert st["failed"] == 1 and "attempt 1" in st["job_states"][0]["detail"]


def test_undefined_lambda_is_listed_not_averaged(tmp_path):
    assert cli("init", spec(tmp_path), tmp_path / "c").returncode == 0
    assert cli("run", tmp_path / "c", "--no-progress").returncode == 0
    rep = json.loads(cli("report", tmp_path / "c", "--json").stdout)
    import csv
    (row,) = list(csv.DictReader(open(rep["csv"])))
    # λ = 0.5 on seeds 1 and 2; seed 3's -4.7 (support graph with loops) is not in the mean
    assert float(row["probe.lambda_mean"]) == 0.5 and int(row["probe.lambda_n"]) == 2
    assert float(row["probe.value_mean"]) == 2.0 and int(row["probe.value_n"]) == 3
    assert [u["metric"] for u in rep["undefined"]] == ["probe.lambda"]
    md = open(rep["markdown"]).read()
    assert "Undefined, so not averaged" in md and "`probe.lambda`" in md and "seed = 3" in md


def test_to_toml_round_trips_a_spec_that_parse_spec_accepts():
    import tomllib

    from nullstress import campaign
    d = {"campaign": {"name": "rt", "operations": ["pack", "solve"], "timeout": 5400.0, "attempts": 2},
         "parameters": {"dim": 2, "grains": 60, "friction": [0.0, 0.5], "seed": [1, 2], "sides": "périodic"},
         "operation": {"solve": {"timeout": 30.5}}}
    text = campaign.to_toml(d)
    assert tomllib.loads(text) == d
    d["parameters"]["sides"] = "periodic"
    assert campaign.parse_spec(tomllib.loads(campaign.to_toml(d))).name == "rt"
    from nullstress import InputError
    with pytest.raises(InputError, match="finite"):
        campaign.to_toml({"parameters": {"width": float("nan")}})
