"""The paper's λ (§4) is the mean field of forces passed down a loop-free support graph: `analyse` says when
the graph has loops (``lambda_defined`` False, the grains on loops counted), so that reports do not average it."""
import numpy as np

import nullstress as ns
from nullstress import isostatic, meanfield


def two_grains_leaning_on_each_other():
    # A and B touch side by side; each also rests on one fixed grain below, so each one's two lowest contacts
    # are that fixed grain and the other: under the §6.1 "lowest" rule A supports B and B supports A.
    s3 = np.sqrt(3.0)
    x = np.array([[0.0, 1.0], [2.0, 1.0], [-1.0, 1.0 - s3], [3.0, 1.0 - s3]])
    net = ns.ContactNetwork.from_arrays(x, [1, 1, 1, 1], fixed=[False, False, True, True],
                                        pairs=[[0, 1], [0, 2], [1, 3]], gravity=1.0)
    return net.with_forces([0.5, 1.0, 1.0], [])


def pocket_disk(theta=np.deg2rad(30)):
    x = np.array([[-2 * np.sin(theta), 0], [2 * np.sin(theta), 0], [0, 2 * np.cos(theta)]])
    net = ns.ContactNetwork.from_arrays(x, [1, 1, 1], fixed=[True, True, False], pairs=[[2, 0], [1, 2]],
                                        gravity=1.0)
    return net.with_forces([net.masses[2] / (2 * np.cos(theta))] * 2, [])


def test_lambda_is_undefined_on_a_support_graph_with_a_loop():
    net = two_grains_leaning_on_each_other()
    sup = isostatic.support_graph(net, rule="lowest")
    assert set(sup.supporters(net)[0]) == {1, 2} and set(sup.supporters(net)[1]) == {0, 3}
    a = meanfield.analyse(net, sup, n_slabs=1)
    assert a["support_loop_grains"] == 2 and a["lambda_defined"] is False


def test_lambda_is_defined_on_the_pocket_disk():
    net = pocket_disk()
    sup = isostatic.support_graph(net, rule="lowest")
    a = meanfield.analyse(net, sup, n_slabs=1)
    assert a["support_loop_grains"] == 0 and a["lambda_defined"] is True
