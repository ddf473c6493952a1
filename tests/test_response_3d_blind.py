"""response_3d's blind ladders continued to a stiffer kappa start from the packs already poured
(studies/response_3d/blind_r7.py place_stages): each seed's finished packs become the continued job's stage
files, named by their own kappa, copied whole, and never over a job that has begun."""
import numpy as np

from helpers import study_script, triangular


def _blind():
    return study_script("response_3d", "blind_r7")


def _net(kappa, shift):
    n = triangular(4, 3)
    return n.replace(positions=n.positions + shift, metadata={**n.metadata, "stiffness": kappa})


def test_place_stages_copies_each_seeds_packs_as_stage_files(tmp_path):
    from nullstress import io
    B = _blind()
    old, new = tmp_path / "old", tmp_path / "new"
    jobs_old, jobs_new = [], []
    for seed in (1, 2, 3):
        (old / str(seed)).mkdir(parents=True)
        (new / str(seed)).mkdir(parents=True)
        jobs_old.append(({"seed": seed}, old / str(seed), {}))
        jobs_new.append(({"seed": seed}, new / str(seed), {}))
    for seed in (1, 2):   # seeds 1, 2 finished their ladder to 1e5 (a 1e4 stage file and the final pack)
        io.write_network(old / str(seed) / "pack.kappa1e+04.h5", _net(1e4, seed))
        io.write_network(old / str(seed) / "pack.h5", _net(1e5, seed + 0.5))
    # seed 3 has nothing to give; seed 2's continued job has begun (its own stage file): left alone
    io.write_network(new / "2" / "pack.kappa1e+04.h5", _net(1e4, 9.0))
    assert B.place_stages(jobs_new, jobs_old) == [1]
    got = sorted(f.name for f in (new / "1").iterdir())
    assert got == ["pack.kappa1e+04.h5", "pack.kappa1e+05.h5"]     # named by each file's own kappa; no temporaries
    a, b = io.read_network(new / "1" / "pack.kappa1e+05.h5"), io.read_network(old / "1" / "pack.h5")
    assert np.array_equal(a.positions, b.positions) and a.metadata["stiffness"] == 1e5
    assert np.allclose(io.read_network(new / "2" / "pack.kappa1e+04.h5").positions, _net(1e4, 9.0).positions)
    assert sorted(f.name for f in (new / "2").iterdir()) == ["pack.kappa1e+04.h5"] and not any((new / "3").iterdir())
    assert B.place_stages(jobs_new, jobs_old) == []                  # a second call places nothing
