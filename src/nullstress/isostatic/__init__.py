"""Counting, forces from geometry, support graphs and Green functions (paper §2, §4, §6.1).

One module per idea; everything is re-exported here, so ``from nullstress import isostatic;
isostatic.solve_forces(...)`` is the way to call it:

* :mod:`.matrix`: the equilibrium matrix ``A`` and Maxwell counting (rank from inertia, §2);
* :mod:`.global_solve`: ``solve_forces``, the global solve ``A f = -load``, its :class:`ForceSolution` and
  the :data:`STATUS` table every solver's ``status`` comes from;
* :mod:`.graph`: structure of a support graph (edges, levels, loops and rise statistics, §6.1);
* :mod:`.rules`: the support rules, one function each, in the :data:`SUPPORT_RULES` registry (the CLI's
  ``--support`` choices read it: a new rule is one entry there);
* :mod:`.solvers`: ``propagate`` (top-down, §4), ``support_solve`` and :class:`LowestBasis`, sharing one
  finishing step and one result type, :class:`SupportSolution` (``PropagateResult``);
* :mod:`.green`: Green functions and floor profiles (§4.2, §6.4); :mod:`.subregions`: counting in compact
  subregions (§2); :mod:`.compare`: ``compare_forces``.

Sign conventions: the force of contact ``c`` on grain ``i`` is ``-f_c n_c + t_c`` and on ``j`` the
opposite; a wall contact puts ``-f_w n_w + t_w`` on its grain. Balance of free grain ``a``: ``sum of
contact forces + load_a = 0``, i.e. ``A f = -load`` (``d M`` rows, one column per normal contact with at
least one free end, then one per wall contact).
"""
from .compare import compare_forces
from .global_solve import STATUS, ForceSolution, _load, solve_forces
from .graph import _support_edges, loop_statistics, support_levels
from .green import boundary_forces, floor_profile, green_function
from .matrix import EquilibriumMatrix, count, equilibrium_matrix
from .rules import (ANCHOR, SUPPORT_RULES, lowest_acyclic, lowest_exclusive, support_graph, support_rule_names,
                    translation_modes)
from .solvers import (LowestBasis, PropagateResult, SupportSolution, _Plan, _prop_kernel, _SquarePlan, propagate,
                      support_solve)
from .subregions import subregion_counts

__all__ = ["equilibrium_matrix", "count", "solve_forces", "ForceSolution", "STATUS", "support_graph",
           "SUPPORT_RULES", "support_rule_names", "support_levels", "loop_statistics", "propagate",
           "PropagateResult", "SupportSolution", "green_function", "floor_profile", "subregion_counts",
           "EquilibriumMatrix", "boundary_forces", "compare_forces", "lowest_acyclic", "translation_modes",
           "ANCHOR", "lowest_exclusive", "support_solve", "LowestBasis"]

_private = (_load, _support_edges, _Plan, _SquarePlan, _prop_kernel)   # re-exported for existing callers
