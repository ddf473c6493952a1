"""The support-rule registry: one place to add a rule, read by the library and by every CLI command."""
import json

import numpy as np
import pytest

from nullstress import InputError, io, isostatic
from nullstress.cli import main
from nullstress.network import SupportKind
from nullstress.packing import lattices as L


def _choices(command, option="--support"):
    """The ``choices`` of ``option`` in ``nullstress COMMAND``, read from the argument parser."""
    import argparse

    from nullstress.cli import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    act = next(a for a in sub.choices[command]._actions if option in a.option_strings)
    return list(act.choices)


@pytest.mark.parametrize("command", ["solve", "count", "meanfield"])
def test_every_command_offers_every_registered_rule(command):
    assert _choices(command) == list(isostatic.SUPPORT_RULES)


def test_stress_offers_the_rules_and_none():
    assert _choices("stress") == list(isostatic.SUPPORT_RULES) + ["none"]


def test_unknown_rule_names_the_registry():
    net, _ = L.triangular_lattice(4, 4)
    with pytest.raises(InputError, match="lowest-exclusive"):
        isostatic.support_graph(net, "highest")


def test_meanfield_lowest_exclusive_on_triangular_lattice(tmp_path, capsys):
    """``nullstress meanfield --support lowest-exclusive``: on the triangular lattice every grain rests on
    its two neighbours below at +-60 degrees from the horizontal (no contact is wanted by two grains), so the
    rule gives the §5 closed form: lambda = tan^2(30 deg) = 1/3, characteristics at +-30 degrees."""
    net, _ = L.triangular_lattice(8, 8)
    sup = isostatic.support_graph(net, "lowest-exclusive")
    net = net.with_forces(*(lambda r: (r.normal_forces, r.wall_normal_forces))(isostatic.propagate(net, sup)))
    p = tmp_path / "tri.h5"
    io.write_network(p, net)                     # no /support: the CLI builds it with the rule asked for
    assert main(["meanfield", str(p), "--support", "lowest-exclusive", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["lambda"] == pytest.approx(1 / 3, abs=1e-12)
    np.testing.assert_allclose(s["angles_deg"], [-30, 30], atol=1e-9)
    # the supports point down-left and down-right at 60 degrees from the horizontal, or are walls
    free = ~net.fixed
    k = sup.kind[free]
    assert np.all((k == SupportKind.CONTACT) | (k == SupportKind.WALL))
