"""The light-cone verdict in ``nullstress compare``: which source heights fit, and the refusal when too few do.

The heights follow the light-cone study's geometry rule (periodic width >= 5 h, pack above the source), so a
compare box 40 d wide takes h = 2, 4, 8 d and a 30 d box only 2 and 4 (too few depths for the exponents).
"""
from nullstress.compare import CompareConfig, light_cone_heights, light_cone_verdict
from nullstress.packing.lattices import triangular_lattice


def _crystal(rows):
    return triangular_lattice(12, rows)[0]


def test_heights_follow_the_width_and_the_pack_height():
    tall = _crystal(30)                      # 30 rows of unit disks: about 26 d high
    assert light_cone_heights(CompareConfig(width=40.0), [tall]) == (2.0, 4.0, 8.0)
    assert light_cone_heights(CompareConfig(width=30.0, height=5.0), [tall]) == (2.0, 4.0)
    assert light_cone_heights(CompareConfig(width=200.0), [tall]) == (2.0, 4.0, 8.0, 16.0)
    short = _crystal(8)                      # about 6 d high: only h = 2 has 3 d of pack above it
    assert light_cone_heights(CompareConfig(width=40.0), [short]) == (2.0,)


def test_too_few_heights_or_packs_is_said_not_guessed():
    tall = _crystal(30)
    v = light_cone_verdict(CompareConfig(width=30.0, height=5.0), [tall, tall])
    assert v["verdict"] == "n/a" and "[2.0, 4.0]" in v["summary"]
    v = light_cone_verdict(CompareConfig(width=40.0), [tall])
    assert v["verdict"] == "n/a" and "2 packs" in v["summary"]
    v = light_cone_verdict(CompareConfig(dim=3, width=40.0), [tall])
    assert v["verdict"] == "n/a" and "2D" in v["summary"]
