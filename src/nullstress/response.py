"""Perturbation-response experiments and their profile metrics (paper §6.4, Fig. 1).

Push one grain with a small force ``δF`` and measure where the extra force arrives: on the floor and on
horizontal cuts between the source and the floor. A null-stress (isostatic, frictionless) pack sends it down a
light cone -- two peaks at ``±√λ h`` in 2D (§4.2) -- while an elastic (frictional) pack spreads it into one
broad peak under the source, the Flamant profile of an elastic half-plane.

Conventions
-----------
* The push on source ``s`` is ``δF = -ε m_s g e_vertical`` (an extra weight, ``direction="vertical"``) or
  ``+ε m_s g e_x`` (``"horizontal"``). ``F = ε m_s g`` is its magnitude; every load below is divided by it.
* The *load* carried by a boundary or a cut is the force component along the push that the lower side
  exerts on the upper side, sign flipped so that it sums to ``+1`` (the sum rule: the floor receives exactly
  the applied force). Floor: the force of the floor (walls named ``floor`` or with normal ``-vertical``, and
  fixed grains) on the grains. Cut at height ``y_c``: the force of the lower grain on the upper grain of every
  contact whose branch crosses ``y_c``, located at the crossing point.
* ``h`` is the height of the source centre above the floor level (the median height of the floor contact
  points). Profiles are ``p(X) h / F`` against ``X = x / h`` in 2D (so ``∫ p dX = 1``) and ``p(ρ) h² / F``
  against ``ρ = r / h`` in 3D (``∫ p 2π ρ dρ = 1``).

References on the same axes: :func:`flamant` (2D), :func:`boussinesq` (3D), the isostatic solver's Green
function (:func:`green_function_response`, exact for rigid frictionless grains) and the mean-field cone at
``√λ`` (:func:`meanfield_cone`).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .errors import InputError
from .network import ContactNetwork
from .stats import Estimate, bootstrap, mean_sem

__all__ = ["flamant", "boussinesq", "floor_contacts", "floor_level", "pile_height", "choose_sources", "push_vector",
           "SourceResponse", "stiffness_responses", "lammps_responses", "lammps_session", "pour_session", "meanfield_lambda", "from_networks", "response_from_forces", "bin_profile",
           "profile_metrics", "Ensemble", "ensemble", "width_exponent", "meanfield_cone", "green_function_response",
           "plot_profiles", "FLAMANT_FWHM", "BOUSSINESQ_FWHM", "delta_network", "delta_stress", "cut_load",
           "plot_delta_sigma", "reference_support", "ProfileMetric", "PROFILE_METRICS", "profile_metric", "pool",
           "SOURCE_METRICS", "draw_floor_profiles"]

#: Full width at half maximum of the Flamant profile over h: (1+X²)^-2 = 1/2 at X² = √2 - 1.
FLAMANT_FWHM = 2.0 * math.sqrt(math.sqrt(2.0) - 1.0)
#: FWHM / h of Boussinesq's sigma_zz ~ (1 + rho^2)^(-5/2): half maximum at rho^2 = 2^(2/5) - 1
BOUSSINESQ_FWHM = 2.0 * math.sqrt(2.0 ** 0.4 - 1.0)


# ------------------------------------------------------------------------------------------- references
def flamant(X):
    """Flamant vertical stress under a point force on an elastic half-plane, ``σ_zz h / F`` at ``X = x/h``.

    ``σ_zz(x) = (2F/π) h³ / (x² + h²)²`` (docs/conventions.md, "Reference solutions"); ``∫ dX = 1``.
    """
    X = np.asarray(X, float)
    return (2.0 / np.pi) / (1.0 + X**2) ** 2


def boussinesq(rho):
    """Boussinesq vertical stress on an elastic half-space, ``σ_zz h² / F`` at ``ρ = r/h``.

    ``σ_zz(r) = (3F/2π) h³ / (r² + h²)^(5/2)``; ``∫ 2πρ dρ = 1``.
    """
    rho = np.asarray(rho, float)
    return (3.0 / (2.0 * np.pi)) / (1.0 + rho**2) ** 2.5


def meanfield_cone(lam, dim=2):
    """Peak offset ``√λ`` (in units of ``h``) of the mean-field light cone (paper §4.2)."""
    if lam is None or not np.isfinite(lam) or lam < 0:
        return float("nan")
    return float(np.sqrt(lam))


# ------------------------------------------------------------------------------------------- geometry
def floor_contacts(network: ContactNetwork):
    """Floor contacts: ``(wall_mask (Nw,), fixed_mask (Nc,))``.

    A wall contact is a floor contact if its wall is named ``floor`` or its normal points down; a contact
    with a fixed grain (a rough floor) is one too.
    """
    v = network.vertical
    names = np.array(list(network.wall_names) + [""], dtype=object)
    lab = network.wall_labels
    wm = (names[np.minimum(lab, len(names) - 1)] == "floor") if network.n_walls else np.zeros(0, bool)
    if network.n_walls:
        wm = wm | (network.wall_normals[:, v] < -0.99)
    fx = network.fixed[network.pairs[:, 0]] ^ network.fixed[network.pairs[:, 1]] if network.n_contacts \
        else np.zeros(0, bool)
    return wm, fx


def floor_level(network: ContactNetwork) -> float:
    """Median height of the floor contact points (flat floor) or of the fixed grains' tops (rough floor)."""
    v = network.vertical
    wm, fx = floor_contacts(network)
    if wm.any():
        g = network.wall_grains[wm]
        pts = network.positions[g, v] + network.radii[g] * network.wall_normals[wm, v]
        return float(np.median(pts))
    if network.fixed.any():
        f = network.fixed
        return float(np.median(network.positions[f, v] + network.radii[f]))
    return float(network.box_lo[v])


def pile_height(network: ContactNetwork) -> float:
    """The pile's height above :func:`floor_level` in mean diameters: its highest free grain centre."""
    v = network.vertical
    return float((network.positions[~network.fixed, v].max() - floor_level(network)) / network.mean_diameter)


def choose_sources(network: ContactNetwork, k: int, *, height=None, margin=5.0, seed=0, tolerance=0.5):
    """Up to ``k`` source grains at height ``height`` (mean diameters above the floor), far from the sides.

    Parameters
    ----------
    height : float, optional
        Target height of the source centre above :func:`floor_level`. Default: half the pile height.
    margin : float
        Minimum distance to a non-periodic side wall, in mean diameters (at least 5).
    tolerance : float
        Accepted ``|height - target|`` in mean diameters (widened until ``k`` grains qualify, up to 3x).

    Returns
    -------
    (k,) int64 rows, spread over the width (sorted by horizontal position).

    Raises
    ------
    InputError
        If no free grain with contacts qualifies.
    """
    net = network
    if k < 1:
        raise InputError(f"--sources must be >= 1; got {k}")
    d0 = net.mean_diameter
    v = net.vertical
    y0 = floor_level(net)
    ok = (~net.fixed) & (net.coordination() >= net.dim)
    for a in range(net.dim - 1):
        if not net.periodic[a]:
            x = net.positions[:, a]
            ok &= (x - net.box_lo[a] >= margin * d0) & (net.box_hi[a] - x >= margin * d0)
    hgt = (net.positions[:, v] - y0) / d0
    if height is None:
        height = 0.5 * float(hgt[ok].max()) if ok.any() else 0.0
    cand = np.zeros(0, np.int64)
    for tol in (tolerance, 2 * tolerance, 3 * tolerance):
        cand = np.nonzero(ok & (np.abs(hgt - height) <= tol))[0]
        if len(cand) >= k:
            break
    if len(cand) == 0:
        raise InputError(f"no grain at height {height:g} d above the floor (±{3 * tolerance:g} d) at least "
                         f"{margin:g} d from the side walls; choose another --height (pile height "
                         f"{hgt[~net.fixed].max():.1f} d)")
    rng = np.random.default_rng(seed)
    # spread: sort by x and take evenly spaced picks, with a random offset
    cand = cand[np.argsort(net.positions[cand, 0])]
    if len(cand) > k:
        step = len(cand) / k
        pick = (np.floor(rng.uniform(0, step) + step * np.arange(k))).astype(np.int64)
        cand = cand[np.minimum(pick, len(cand) - 1)]
    return cand


def push_vector(network: ContactNetwork, source: int, eps: float, direction="vertical") -> np.ndarray:
    """The push ``δF`` (d,) on ``source``: ``-ε m g`` along the vertical or ``+ε m g`` along x."""
    g = float(network.metadata.get("gravity", 0.0) or 0.0)
    if g <= 0:
        w = np.linalg.norm(network.body_forces[source])
        if w <= 0:
            raise InputError("cannot scale the push: the network has no 'gravity' metadata and the source "
                             "grain no body force")
        mg = float(w)
    else:
        mg = float(network.masses[source] * g)
    out = np.zeros(network.dim)
    if direction == "vertical":
        out[network.vertical] = -eps * mg
    elif direction == "horizontal":
        out[0] = eps * mg
    else:
        raise InputError(f"direction must be 'vertical' or 'horizontal'; got {direction!r}")
    return out


# ------------------------------------------------------------------------------------------- one source
@dataclass
class SourceResponse:
    """The measured response to one push.

    Attributes
    ----------
    source : int
        Row of the pushed grain. ``h`` its height above the floor level.
    push : (d,) float
        The applied ``δF``; ``F = |push|``.
    floor_offsets : (n_f, d-1) float
        Horizontal offset (minimum image) of each floor contact point from the source.
    floor_loads : (n_f,) float
        Load of each floor contact along the push, over ``F`` (sums to 1 for a balanced response).
    cuts : dict
        ``depth_fraction -> (offsets (n, d-1), loads (n,))`` on horizontal cuts at ``y_s - fraction h``.
    d_normal_forces, d_wall_normal_forces : arrays
        Contact and wall normal-force changes (force units).
    above_fraction : float
        Share of ``Σ|Δf|`` carried by contacts whose two grains are both above the source centre.
    linearity, contacts_changed, residual : float, int, float
        ``|Δ(+ε) + Δ(-ε)| / |Δ(+ε)|`` and contacts made or broken (LAMMPS; 0 and nan for linear methods),
        and the force-balance residual of the response relative to ``F``.
    """

    source: int
    h: float
    push: np.ndarray
    floor_offsets: np.ndarray
    floor_loads: np.ndarray
    cuts: dict
    d_normal_forces: np.ndarray
    d_wall_normal_forces: np.ndarray
    above_fraction: float
    linearity: float = 0.0
    contacts_changed: int = 0
    residual: float = float("nan")
    method: str = "stiffness"
    contact_force_changes: np.ndarray | None = field(default=None, repr=False)
    wall_force_changes: np.ndarray | None = field(default=None, repr=False)

    @property
    def F(self) -> float:
        return float(np.linalg.norm(self.push))

    @property
    def floor_sum(self) -> float:
        return float(self.floor_loads.sum())

    @property
    def floor_abs_sum(self) -> float:
        """``Σ|p|``: 1 for an all-positive response; large when the response alternates in sign."""
        return float(np.abs(self.floor_loads).sum())


def response_from_forces(network: ContactNetwork, source: int, push, contact_force_changes,
                         wall_force_changes, d_normal_forces, d_wall_normal_forces, *,
                         depth_fractions=(0.25, 0.5, 0.75), method="stiffness", residual=float("nan"),
                         linearity=0.0, contacts_changed=0) -> SourceResponse:
    """Floor and cut profiles from the change of every contact force vector (on grain ``i``) and wall force.

    This is shared by every method: the stiffness matrix, LAMMPS differences and solver Green functions.
    """
    net = network
    d, v = net.dim, net.vertical
    hor = np.arange(d - 1)
    push = np.asarray(push, float)
    F = float(np.linalg.norm(push))
    if F <= 0:
        raise InputError("the push must be non-zero")
    e = -push / F  # unit vector of the load: sums of loads along e are +1
    xs = net.positions[source]
    y0 = floor_level(net)
    h = float(xs[v] - y0)
    if h <= 0:
        raise InputError(f"source {source} is not above the floor (h = {h:g})")
    dFc = np.asarray(contact_force_changes, float)
    dFw = np.asarray(wall_force_changes, float)
    wm, fx = floor_contacts(net)
    # floor walls: force of the floor on the grain, along -push direction... measured as the load it carries
    g = net.wall_grains[wm]
    pts_w = net.positions[g] + net.radii[g][:, None] * net.wall_normals[wm]
    loads_w = dFw[wm] @ e
    # fixed-grain contacts: force of the fixed grain on the free one
    i, j = net.pairs[fx, 0], net.pairs[fx, 1]
    i_free = ~net.fixed[i]
    on_free = np.where(i_free[:, None], dFc[fx], -dFc[fx])
    free = np.where(i_free, i, j)
    nrm = np.where(i_free[:, None], net.normals[fx], -net.normals[fx])
    pts_f = net.positions[free] + net.radii[free][:, None] * nrm
    loads_f = on_free @ e
    pts = np.concatenate([pts_w, pts_f])
    loads = np.concatenate([loads_w, loads_f]) / F
    offs = net.minimum_image(pts[:, hor] - xs[hor], hor)
    # cuts: contacts whose branch crosses y_c; the lower grain's force on the upper one
    cuts = {}
    yi = net.positions[net.pairs[:, 0], v]
    ly = net.branch_vectors[:, v]
    yj = yi + ly
    for fr in depth_fractions:
        yc = xs[v] - fr * h
        cross = (np.minimum(yi, yj) < yc) & (np.maximum(yi, yj) >= yc) & (ly != 0)
        s = (yc - yi[cross]) / ly[cross]
        xc = net.positions[net.pairs[cross, 0]][:, hor] + s[:, None] * net.branch_vectors[cross][:, hor]
        # force on the upper grain: i is upper where ly < 0 (then the force on i is the lower grain's push)
        up_is_i = ly[cross] < 0
        f_on_upper = np.where(up_is_i[:, None], dFc[cross], -dFc[cross])
        cuts[float(fr)] = (net.minimum_image(xc - xs[hor], hor), (f_on_upper @ e) / F)
    # response above the source
    above = (net.positions[net.pairs[:, 0], v] > xs[v]) & (net.positions[net.pairs[:, 1], v] > xs[v])
    tot = np.abs(d_normal_forces).sum()
    above_fraction = float(np.abs(d_normal_forces[above]).sum() / tot) if tot > 0 else 0.0
    return SourceResponse(int(source), h, push, offs, loads, cuts, np.asarray(d_normal_forces),
                          np.asarray(d_wall_normal_forces), above_fraction, linearity, contacts_changed,
                          residual, method, dFc, dFw)


def stiffness_responses(network: ContactNetwork, sources, eps=1e-3, direction="vertical", *, matrix=None,
                        prestress=True, depth_fractions=(0.25, 0.5, 0.75), progress=None):
    """Linear responses of ``network`` to a push on each source, from one factorisation of its stiffness.

    Parameters
    ----------
    network : ContactNetwork
        A static pack with ``k_n``, ``k_t``, ``friction`` and ``gravity`` in its metadata.
    sources : sequence of int
    eps : float
        Push in units of the source's weight. The result is linear in ``eps``; it only sets the units.
    matrix : StiffnessMatrix, optional
        Reuse a matrix built by :func:`nullstress.stiffness.build`.
    progress : callable, optional
        Called with an iterable of sources, returns an iterable (e.g. ``tqdm``).

    Returns
    -------
    list of SourceResponse
    """
    from . import stiffness
    K = matrix if matrix is not None else stiffness.build(network, prestress=prestress)
    sources = [int(s) for s in sources]
    out = []
    # sources are solved in blocks of columns of one multi-right-hand-side solve (the same factorisation)
    blocks = [sources[i:i + _SOLVE_BLOCK] for i in range(0, len(sources), _SOLVE_BLOCK)]
    tick = iter(progress(sources)) if progress else None   # the progress bar still counts sources
    for block in blocks:
        Fv = np.zeros((network.n_grains, network.dim, len(block)))
        for c, s in enumerate(block):
            Fv[s, :, c] = push_vector(network, s, eps, direction)
        for c, (s, r) in enumerate(zip(block, K.solve(Fv))):
            out.append(response_from_forces(network, s, Fv[s, :, c], r.contact_force_changes,
                                            r.wall_force_changes, r.normal_forces, r.wall_normal_forces,
                                            depth_fractions=depth_fractions, method="stiffness",
                                            residual=r.residual))
            if tick is not None:
                next(tick, None)
    return out


#: sources per multi-column solve in :func:`stiffness_responses` (memory: n_dof x this many doubles)
_SOLVE_BLOCK = 32


def _force_vectors(net: ContactNetwork):
    fc = -net.normal_forces[:, None] * net.normals + net.tangential_forces
    fw = -net.wall_normal_forces[:, None] * net.wall_normals + net.wall_tangential_forces
    return fc, fw


def _contact_keys(net):
    return net.ids[net.pairs[:, 0]] * (int(net.ids.max()) + 1) + net.ids[net.pairs[:, 1]]


def _wall_keys(net):
    return net.ids[net.wall_grains] * 64 + net.wall_labels


def from_networks(before: ContactNetwork, after: ContactNetwork, source: int, push, *, minus=None,
                  depth_fractions=(0.25, 0.5, 0.75), method="lammps") -> SourceResponse:
    """Response as the difference of two static networks (e.g. LAMMPS before and after ``fix addforce``).

    Contacts are matched by the LAMMPS ids of their grains (walls by grain id and wall label); a contact
    present in only one network counts as made or broken, with its whole force as the change. With
    ``minus`` (the state under ``-push``), ``linearity = |Δ(+) + Δ(-)| / |Δ(+)|`` over all contact and wall
    normal forces, and the response is the antisymmetric part ``(Δ(+) - Δ(-)) / 2`` (second order cancels).
    """
    if before.n_grains != after.n_grains or np.any(before.ids != after.ids):
        raise InputError("the two networks must hold the same grains in the same rows (same LAMMPS ids)")

    def diff(aft):
        kb, ka = _contact_keys(before), _contact_keys(aft)
        union = np.union1d(kb, ka)
        fcb, fwb = _force_vectors(before)
        fca, fwa = _force_vectors(aft)
        ib = np.searchsorted(union, kb)
        ia = np.searchsorted(union, ka)
        dF = np.zeros((len(union), before.dim))
        dF[ia] += fca
        dF[ib] -= fcb
        dfn = np.zeros(len(union))
        dfn[ia] += aft.normal_forces
        dfn[ib] -= before.normal_forces
        changed = len(union) - len(np.intersect1d(kb, ka))
        wb, wa = _wall_keys(before), _wall_keys(aft)
        wu = np.union1d(wb, wa)
        jb, ja = np.searchsorted(wu, wb), np.searchsorted(wu, wa)
        dW = np.zeros((len(wu), before.dim))
        dW[ja] += fwa
        dW[jb] -= fwb
        dwn = np.zeros(len(wu))
        dwn[ja] += aft.wall_normal_forces
        dwn[jb] -= before.wall_normal_forces
        changed += len(wu) - len(np.intersect1d(wb, wa))
        # back onto the rows of `before` (made contacts are dropped from the profiles but counted)
        return dF[ib], dW[jb], dfn[ib], dwn[jb], dfn, dwn, changed

    dF, dW, dfn, dwn, allf, allw, changed = diff(after)
    lin = 0.0
    if minus is not None:
        mF, mW, mfn, mwn, allfm, allwm, changed_m = diff(minus)
        changed = max(changed, changed_m)
        num = np.sqrt(np.sum((dfn + mfn) ** 2) + np.sum((dwn + mwn) ** 2))
        den = np.sqrt(np.sum(dfn**2) + np.sum(dwn**2))
        lin = float(num / den) if den > 0 else float("nan")
        dF, dW, dfn, dwn = (dF - mF) / 2, (dW - mW) / 2, (dfn - mfn) / 2, (dwn - mwn) / 2
    push = np.asarray(push, float)
    resp = response_from_forces(before, source, push, dF, dW, dfn, dwn, depth_fractions=depth_fractions,
                                method=method, linearity=lin, contacts_changed=int(changed))
    resp.residual = abs(resp.floor_sum - 1.0)
    return resp


# ------------------------------------------------------------------------------------------- LAMMPS
def _add_force(sim, row, vec):
    """``fix addforce`` on one grain through :meth:`Simulation.add_force`."""
    sim.add_force([int(row)], [float(x) for x in np.asarray(vec, float).ravel()])


def lammps_responses(sim, base: ContactNetwork, sources, eps=1e-2, direction="vertical", *, progress=None,
                     depth_fractions=(0.25, 0.5, 0.75), timing=None, resettle_ftol=None):
    """Ground truth: push each source in the settled LAMMPS state with ``fix addforce``, re-settle, subtract.

    Protocol per source: ``+δF`` -> re-settle (viscous then static phase, the same measured static
    criterion as the pack) -> extract; ``-δF`` -> re-settle -> extract; force off -> re-settle -> extract, the
    baseline of the next source (so slow drift of the unperturbed state does not accumulate). The response is
    ``(Δ(+) - Δ(-)) / 2`` and ``linearity = |Δ(+) + Δ(-)| / |Δ(+)|`` (:func:`from_networks`). The same LAMMPS
    instance is used throughout, so tangential contact history is kept.

    Parameters
    ----------
    sim : nullstress.engine.Simulation
        Holding the settled pack ``base`` (as returned by ``sim.extract``).
    eps : float
        Push in units of the source's weight ``m g``.
    timing : dict, optional
        Filled with ``steps`` and ``seconds`` lists of every re-settle.
    resettle_ftol : float, optional
        Static criterion of the re-settles, max |net force| < ``resettle_ftol`` m g (default: the pack's own,
        1e-6). Each re-settle stops anywhere inside that tolerance, so the response carries an error of order
        ``ftol / eps`` relative to the push: at kappa = 1e6, eps = 1e-2, the floor profile differed from the
        stiffness response by 1.23e-2 with ftol 1e-6 and by 1.16e-3 with 1e-7 (and 4.8e-3 with ftol 1e-6,
        eps 3e-2), on the same 1000-disk pack and source (studies/light_cone). The criterion is restored after.

    Returns
    -------
    list of SourceResponse
    """
    if resettle_ftol is not None:
        if not float(resettle_ftol) > 0:
            raise InputError(f"resettle_ftol={resettle_ftol}: expected a static tolerance > 0 (m g)")
        old_ftol = sim.number("ftol")
        sim.command("variable ftol delete", "resettle")
        sim.command(f"variable ftol index {float(resettle_ftol)!r}", "resettle")
    try:
        return _lammps_pushes(sim, base, sources, eps, direction, progress, depth_fractions, timing)
    finally:
        if resettle_ftol is not None:
            sim.command("variable ftol delete", "resettle")
            sim.command(f"variable ftol index {old_ftol!r}", "resettle")


def _lammps_pushes(sim, base, sources, eps, direction, progress, depth_fractions, timing):
    """The ±ε pushes of :func:`lammps_responses`, one source after the other."""
    md = dict(base.metadata)
    out = []
    it = progress(list(sources)) if progress else sources
    for s in it:
        push = push_vector(base, s, eps, direction)
        states = []
        for vec in (push, -push, None):
            s0 = sim.step
            t0 = time.perf_counter()
            if vec is None:
                sim.clear_force("push")
            else:
                _add_force(sim, s, vec)
            sim.restart_settle()
            sim.settle()
            states.append(sim.extract(metadata=md))
            if timing is not None:
                timing.setdefault("steps", []).append(sim.step - s0)
                timing.setdefault("seconds", []).append(time.perf_counter() - t0)
        out.append(from_networks(base, states[0], s, push, minus=states[1], depth_fractions=depth_fractions))
        base = states[2]
    return out


def lammps_session(network: ContactNetwork, restart=None, log=None):
    """A LAMMPS simulation holding ``network``'s pack, settled, and its baseline network:
    :func:`nullstress.packing.pour.load_session` (the restart's contact history when given, else the stored
    configuration re-settled: for frictional packs the returned baseline, not ``network``, is the state the
    responses are measured about)."""
    from .packing.pour import load_session
    return load_session(network, restart=restart, log=log)


def green_function_response(network: ContactNetwork, source: int, push, *, support=None,
                            depth_fractions=(0.25, 0.5, 0.75)) -> SourceResponse:
    """The isostatic solver's Green function (exact for rigid frictionless grains) as a :class:`SourceResponse`.

    Uses :func:`nullstress.isostatic.green_function` with ``support`` (default: the §6.1 ``lowest`` support
    graph of ``network``). Nothing above the source responds (the solve is unidirectional).
    """
    from . import isostatic
    if support is None:
        support = isostatic.support_graph(network, rule="lowest")
    gf = isostatic.green_function(network, support, int(source), np.asarray(push, float))
    fn = np.asarray(gf.normal_forces, float)
    fw = np.asarray(gf.wall_normal_forces, float)
    dFc = -fn[:, None] * network.normals
    dFw = -fw[:, None] * network.wall_normals
    return response_from_forces(network, source, push, dFc, dFw, fn, fw, depth_fractions=depth_fractions,
                                method="green_function", residual=float(gf.residual_mg))


def meanfield_lambda(network: ContactNetwork, support=None) -> float:
    """Mean-field ``λ = τ^011 / τ^000`` of the bulk (paper §4.2; :mod:`nullstress.meanfield`), or nan (also,
    quietly, for a network without grains: a frictional pack after ``without_rattlers()``)."""
    try:
        from . import isostatic, meanfield
        if support is None:
            support = isostatic.support_graph(network, rule="lowest")
        mf = meanfield.mean_field(network, support)
        return float(meanfield.axial(mf.tau).lam)
    except Exception:  # noqa: BLE001 -- a reference curve only; absent when the pack has no valid support
        return float("nan")


def pour_session(params, log=None):
    """Pour and settle a pack in LAMMPS and keep the instance: ``(Simulation, network, SettleReport)``.

    :func:`nullstress.packing.pour.pour_session` (the one in-process pour: insertion check, settle route,
    metadata record); the caller owns the simulation, so responses are measured in exactly the settled state
    with its contact history.
    """
    from .packing.pour import pour_session as _session
    sim, net, rep = _session(params, log=log)
    return sim, net, rep


# ------------------------------------------------------------------------------------------- Δσ maps
def delta_network(network: ContactNetwork, response: SourceResponse) -> ContactNetwork:
    """The response as a network: the same geometry carrying the force *changes* and the push as body force.

    Each contact's change of force vector on grain ``i`` (``ΔF_i``, the normal's turn included) is split
    along the unperturbed normal into ``Δf = -ΔF_i·n`` and ``Δt = ΔF_i - (ΔF_i·n) n``, so that the
    network's ``-Δf n + Δt`` (docs/conventions.md) is exactly ``ΔF_i``; walls likewise. The body force is the push on
    the source, zero elsewhere. The grains of this network are in balance when the response is, so the
    coarse-grained stress of it obeys ``∂_j Δσ^ij = Δb^i`` (paper Eq. (balance)).

    The geometry is the unperturbed one: ``Δσ = Σ_c ΔP_c ⊗ l_c`` to first order, dropping ``P_c ⊗ Δl_c``,
    which is smaller by the overlap ``f / (k_n d) ~ 1/kappa`` and carries no net force across a cut.
    """
    if response.contact_force_changes is None:
        raise InputError("this response carries no per-contact force vectors (made before they were kept)")
    dF = np.asarray(response.contact_force_changes, float)
    dW = np.asarray(response.wall_force_changes, float)
    n, nw = network.normals, network.wall_normals
    df = -np.einsum("ck,ck->c", dF, n)
    dt = dF + df[:, None] * n
    dfw = -np.einsum("ck,ck->c", dW, nw) if len(dW) else np.zeros(0)
    dtw = dW + dfw[:, None] * nw if len(dW) else np.zeros((0, network.dim))
    body = np.zeros((network.n_grains, network.dim))
    body[response.source] = response.push
    return network.with_forces(df, dfw, dt, dtw).replace(body_forces=body)


def delta_stress(network: ContactNetwork, response: SourceResponse, width=1.0, cells=None, kernel="gaussian"):
    """Coarse-grained ``Δσ`` of a response (:func:`nullstress.stress.coarse_grain` of :func:`delta_network`).

    ``cells`` defaults to about two cells per mean diameter. Returns the :class:`~nullstress.stress.StressField`
    (``sigma`` is ``Δσ`` in force units: divide by ``F = |push|`` for the per-unit-load map).
    """
    from . import stress
    if cells is None:
        L = network.box_hi - network.box_lo
        cells = [max(4, int(np.ceil(2 * L[k] / network.mean_diameter))) for k in range(network.dim)]
    return stress.coarse_grain(delta_network(network, response), width, cells, kernel=kernel, walls="point")


def cut_load(field, height) -> float:
    """``∫ Δσ^{zz} dA`` over the horizontal grid plane nearest ``height``: the vertical load crossing it.

    Sum rule: between the source and the floor, farther than the kernel cutoff from both, this is the
    vertical push ``F`` (``∂_j σ^zj = b^z`` integrated over a periodic plane); above the source it is 0.
    """
    g = field.grid
    v = g.dim - 1
    zs = g.axes[v]
    k = int(np.argmin(np.abs(zs - height)))
    plane = np.take(field.sigma[..., v, v], k, axis=v)
    return float(plane.sum() * np.prod(np.delete(g.spacing, v)))


def plot_delta_sigma(path, network: ContactNetwork, responses, width=1.0, overwrite=True, title=None):
    """Mean ``Δσ^{zz} h^{d-1} / F`` around the source (2D packs; 3D: the ``y = y_s`` section), Fig. 1's panels.

    Every source's field is shifted so the source sits at the origin (periodic direction) and scaled by
    its ``F`` and ``h``; the maps are averaged on the common grid of offsets.
    """
    from .plots import _plt, save
    plt = _plt()
    acc, ext = None, None
    for r in responses:
        fld = delta_stress(network, r, width)
        g = fld.grid
        v = g.dim - 1
        szz = fld.sigma[..., v, v] / r.F * r.h ** (g.dim - 1)
        if g.dim == 3:
            szz = np.take(szz, int(np.argmin(np.abs(g.axes[1] - network.positions[r.source, 1]))), axis=1)
        shift = int(round((network.positions[r.source, 0] - g.axes[0][0]) / g.spacing[0])) - g.shape[0] // 2
        szz = np.roll(szz, -shift, axis=0) if network.periodic[0] else szz
        acc = szz if acc is None else acc + szz if acc.shape == szz.shape else acc
        ext = [-g.shape[0] // 2 * g.spacing[0] / r.h, (g.shape[0] - g.shape[0] // 2) * g.spacing[0] / r.h,
               (g.axes[v][0] - floor_level(network)) / r.h, (g.axes[v][-1] - floor_level(network)) / r.h]
    acc = acc / len(responses)
    fig, ax = plt.subplots(figsize=(6, 4))
    lim = np.nanpercentile(np.abs(acc), 99.5) or 1.0
    im = ax.imshow(acc.T, origin="lower", extent=ext, cmap="RdBu_r", vmin=-lim, vmax=lim, aspect="auto")
    fig.colorbar(im, ax=ax, label="Δσ^zz h / F" if network.dim == 2 else "Δσ^zz h² / F")
    ax.set_ylim(max(ext[2], -0.2), min(ext[3], 1.6))   # floor to just above the source (at 1)
    ax.set_xlabel("x / h (source at 0)")
    ax.set_ylabel("height above floor / h")
    if title:
        ax.set_title(title, fontsize=8)
    fig.tight_layout()
    save(fig, path, overwrite=overwrite)


def reference_support(network: ContactNetwork, drop_rattlers=True, basis_fallback=True, max_grains=4000):
    """The isostatic reference for the Green function: an acyclic support graph, or the lowest basis.

    Grains with fewer than ``d + 1`` contacts (walls included) carry no determinate share of the load in an
    isostatic pack; with ``drop_rattlers`` they and their contacts are removed by
    :meth:`ContactNetwork.filter` (repeatedly, as removing one may make another). Then the §6.1 ``lowest``
    support graph is built. If it has closed loops — as on every LAMMPS pack measured (no acyclic choice of
    ``d`` supporters exists there, see :func:`nullstress.isostatic.lowest_acyclic`) — and ``basis_fallback``,
    the reference is :class:`nullstress.isostatic.LowestBasis`: the isostatic sub-pack of the ``d M`` lowest
    independent contacts, unique forces for every load with the sum rule exact, but with a response that is
    not zero above the source. Without the fallback the loop error is raised.

    Returns ``(network_used, support_or_basis, kept_rows)``; responses must be measured on ``network_used``.
    """
    from . import isostatic
    from .errors import LoopError
    net, kept = network.without_rattlers() if drop_rattlers else (network, np.arange(network.n_grains))
    sup = isostatic.support_graph(net, rule="lowest")
    if len(isostatic.support_levels(net, sup)["stuck"]) == 0:  # acyclic: the unidirectional Green function
        return net, sup, kept
    if not basis_fallback or net.n_free > max_grains:
        raise LoopError(f"the lowest support graph of this pack has closed loops and the lowest-basis "
                        f"reference is {'off' if not basis_fallback else f'limited to {max_grains} grains'}")
    return net, isostatic.LowestBasis(net), kept


# ------------------------------------------------------------------------------------------- profiles
def bin_profile(offsets, loads, h, dim, edges):
    """Binned load density: ``p h / F`` per unit ``X`` (2D) or ``p h² / F`` per unit area (3D).

    ``offsets`` (n, d-1) are absolute; ``edges`` are in units of ``h`` (2D: signed ``X``; 3D: radial ``ρ``).
    """
    offsets = np.asarray(offsets, float).reshape(len(loads), -1)
    if dim == 2:
        X = offsets[:, 0] / h
        w = np.diff(edges)
    else:
        X = np.linalg.norm(offsets, axis=1) / h
        w = np.pi * np.diff(np.asarray(edges) ** 2)
    s, _ = np.histogram(X, bins=edges, weights=loads)
    return s / w


def _symmetrise(X, p, dim):
    if dim == 3:
        return X, p
    half = len(X) // 2
    ps = 0.5 * (p[half:] + p[:half][::-1])
    return X[half:], ps


@dataclass(frozen=True)
class ProfileMetric:
    """One number measured on a floor (or cut) profile: the one place a response metric is defined.

    ``function(X, p, k)`` gets the symmetrised profile (``X >= 0`` in units of ``h``, values ``p``) and the
    index ``k`` of its maximum, and returns a float. ``label`` is the column header of the tables
    (``nullstress compare``, ``respond``); ``table`` says whether the compare table shows it.
    """

    name: str
    label: str
    function: Callable
    table: bool = True


PROFILE_METRICS: dict = {}


def profile_metric(name: str, label: str, *, table: bool = True):
    """Register ``function(X, p, k) -> float`` as a profile metric (decorator).

    A registered metric is measured by :func:`profile_metrics`, bootstrapped by :func:`ensemble`, reported by
    :func:`respond`, aggregated and shown by :mod:`nullstress.compare`: adding one is this one change.
    """
    def deco(function):
        if name in PROFILE_METRICS:
            raise ValueError(f"profile metric {name!r} is already registered")
        PROFILE_METRICS[name] = ProfileMetric(name, label, function, table)
        return function
    return deco


@profile_metric("lambda_from_peaks", "λ from peaks")
def _lambda_from_peaks(X, p, k):
    """``(peak separation / 2h)² = peaks_over_h²``: the cone ``±√λ h`` (§4.2); 0 for a central peak."""
    return float(X[k]) ** 2 if k > 0 else 0.0


@profile_metric("fwhm_over_h", "FWHM/h")
def _fwhm_over_h(X, p, k):
    """Twice the outermost ``|X|`` where the profile falls to half its maximum (linear interpolation).
    Flamant: ``2 √(√2 - 1) = 1.287``."""
    half = p[k] / 2
    beyond = np.nonzero(p[k:] < half)[0]
    if not len(beyond):
        return float("nan")
    m = k + beyond[0]
    return float(2 * (X[m - 1] + (p[m - 1] - half) * (X[m] - X[m - 1]) / (p[m - 1] - p[m])))


@profile_metric("two_peak_index", "two-peak index")
def _two_peak_index(X, p, k):
    """Value at zero offset over the peak value (1 for a single central peak, < 1 for two peaks or a ring
    with a dip between them); the first bin (``|X| = ΔX/2``) is the best estimate of the centre."""
    return float(p[0] / p[k])


@profile_metric("peaks_over_h", "peak |X|/h", table=False)
def _peaks_over_h(X, p, k):
    """``|X|`` of the maximum; the peaks sit at ``±`` it (2D), the ring at it (3D)."""
    return float(X[k]) if k > 0 else 0.0


def profile_metrics(centres, p, dim=2) -> dict:
    """Every registered :data:`PROFILE_METRICS` of a profile (binned at ``centres``, units of h).

    2D profiles are symmetrised first (``X -> |X|``; bins must be symmetric about 0, even in number). A
    profile with no positive value gives NaN for every metric. The metrics (see each function): 
    ``lambda_from_peaks``, ``fwhm_over_h``, ``two_peak_index``, ``peaks_over_h``.
    """
    X, ps = _symmetrise(np.asarray(centres, float), np.asarray(p, float), dim)
    if not np.any(np.isfinite(ps)) or np.nanmax(ps) <= 0:
        return {name: float("nan") for name in PROFILE_METRICS}
    k = int(np.nanargmax(ps))
    return {name: m.function(X, ps, k) for name, m in PROFILE_METRICS.items()}


def width_exponent(depths, widths) -> float:
    """Slope of ``log width`` against ``log depth`` (1 propagating or elastic, 1/2 diffusive)."""
    depths, widths = np.asarray(depths, float), np.asarray(widths, float)
    ok = np.isfinite(widths) & (widths > 0) & (depths > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(depths[ok]), np.log(widths[ok]), 1)[0])


@dataclass
class Ensemble:
    """Ensemble-averaged profiles and metrics of many :class:`SourceResponse` (sources and packs).

    Attributes
    ----------
    dim : int
    edges, centres : (nb+1,), (nb,) float
        Bin edges and centres in units of ``h`` (2D: signed ``X``; 3D: radial ``ρ``).
    floor : (n_src, nb) float
        Per-source floor profiles; ``floor_mean``, ``floor_sem`` their mean and standard error.
    cuts : dict
        ``fraction -> (n_src, nb)`` per-source profiles on cuts, in units of that cut's depth ``fraction h``.
    metrics : dict
        Each metric of the mean floor profile as ``{"value", "sem"}`` (sem: bootstrap over sources), plus
        per-source means with standard errors of ``floor_abs_sum``, ``floor_sum``, ``above_fraction``,
        ``linearity``, ``contacts_changed``, ``h``; ``width_exponent`` from the cut and floor widths.
    """

    dim: int
    edges: np.ndarray
    centres: np.ndarray
    floor: np.ndarray
    cuts: dict
    metrics: dict
    per_source: dict = field(default_factory=dict)

    @property
    def floor_mean(self):
        return self.floor.mean(axis=0)

    @property
    def floor_sem(self):
        n = len(self.floor)
        return self.floor.std(axis=0, ddof=1) / np.sqrt(n) if n > 1 else np.full(self.floor.shape[1], np.nan)


SOURCE_METRICS = ("floor_abs_sum", "floor_sum", "above_fraction", "linearity", "contacts_changed", "h", "residual")
"""Per-source numbers of a :class:`SourceResponse` that :func:`ensemble` averages (mean ± standard error)."""


def _vs(e: Estimate) -> dict:
    return {"value": e.value, "sem": e.sem}


def ensemble(responses, *, bin_width=0.1, x_max=None, n_boot=200, seed=0) -> Ensemble:
    """Bin every response, average over the ensemble, and measure the metrics with standard errors.

    Parameters
    ----------
    responses : list of SourceResponse (all of the same dimension)
    bin_width : float
        Bin width in units of ``h``.
    x_max : float, optional
        Profile half-range in units of ``h``; default 3 (the Flamant profile is below 1% of its peak there).
    """
    if not responses:
        raise InputError("no responses to average")
    dim = len(responses[0].push)
    x_max = 3.0 if x_max is None else float(x_max)
    nb = max(2, int(round(x_max / bin_width)))
    edges = np.linspace(-nb * bin_width, nb * bin_width, 2 * nb + 1) if dim == 2 else \
        np.linspace(0.0, nb * bin_width, nb + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    floor = np.array([bin_profile(r.floor_offsets, r.floor_loads, r.h, dim, edges) for r in responses])
    fracs = sorted(responses[0].cuts)
    cuts = {fr: np.array([bin_profile(r.cuts[fr][0], r.cuts[fr][1], fr * r.h, dim, edges) for r in responses])
            for fr in fracs}
    per = {k: np.asarray([getattr(r, k) for r in responses], float) for k in SOURCE_METRICS}
    return _measure(dim, edges, centres, floor, cuts, per, n_boot=n_boot, seed=seed)


def _measure(dim, edges, centres, floor, cuts, per, *, n_boot=200, seed=0) -> Ensemble:
    """The metrics of an ensemble of binned profiles: bootstrap over sources (:func:`nullstress.stats.bootstrap`)
    for the profile metrics of the mean profile, mean ± sem of the per-source numbers, the width exponent."""
    boot = bootstrap(floor, lambda f: profile_metrics(centres, f.mean(axis=0), dim), n_boot=n_boot, seed=seed)
    met = {k: e.value for k, e in boot.items()}
    metrics = {k: _vs(e) for k, e in boot.items()}
    for key, vals in per.items():
        metrics[key] = _vs(mean_sem(vals))
    # width against depth: FWHM of the mean cut profiles (in units of each cut's depth) times the depth
    hm = float(np.mean(per["h"]))
    depths, widths = [], []
    for fr in sorted(cuts):
        w = profile_metrics(centres, cuts[fr].mean(axis=0), dim)["fwhm_over_h"]
        depths.append(fr * hm)
        widths.append(w * fr * hm)
    depths.append(hm)
    widths.append(met["fwhm_over_h"] * hm)
    metrics["width_exponent"] = {"value": width_exponent(depths, widths), "sem": float("nan")}
    metrics["cut_fwhm"] = {"depths": depths, "widths": widths}
    return Ensemble(dim, edges, centres, floor, cuts, metrics, per)


def pool(ensembles, *, n_boot=200, seed=0) -> Ensemble:
    """One :class:`Ensemble` of every source of several (e.g. the packs of one friction), measured anew.

    The profiles must share their bins. The profile metrics are of the pooled mean profile, with bootstrap
    errors over the pooled sources (as :func:`ensemble` measures one pack's).
    """
    ensembles = list(ensembles)
    if not ensembles:
        raise InputError("no ensembles to pool")
    e0 = ensembles[0]
    if any(e.dim != e0.dim or not np.array_equal(e.edges, e0.edges) for e in ensembles):
        raise InputError("ensembles to pool must share their dimension and profile bins (same --bin and x_max)")
    floor = np.concatenate([e.floor for e in ensembles])
    cuts = {fr: np.concatenate([e.cuts[fr] for e in ensembles]) for fr in e0.cuts}
    per = {k: np.concatenate([e.per_source[k] for e in ensembles]) for k in e0.per_source}
    return _measure(e0.dim, e0.edges, e0.centres, floor, cuts, per, n_boot=n_boot, seed=seed)


# ------------------------------------------------------------------------------------------- figure
def draw_floor_profiles(ax, ensembles: dict, *, green=None, green_note=None, lam=None, reference_label=None,
                        cone_legend=False, references=None):
    """Floor profiles (mean ± sem) of ``ensembles`` (label -> :class:`Ensemble`) on ``ax``, with the
    Flamant (2D) / Boussinesq (3D) reference, the isostatic Green function ``green`` (an Ensemble; or, with
    ``green_note``, only a legend entry saying why it is not drawn) and the mean-field cone at ``±√λ``
    (drawn for ``λ > 0`` only: a negative ``λ`` has no real cone). ``references``: further curves, label ->
    ``(X, p)`` in the same units (e.g. the finite-layer elastic profiles of :mod:`nullstress.elastic`)."""
    first = next(iter(ensembles.values()))
    X = first.centres
    Xf = np.linspace(X.min(), X.max(), 400)
    ref = flamant(Xf) if first.dim == 2 else boussinesq(Xf)
    for lab, en in ensembles.items():
        ax.errorbar(en.centres, en.floor_mean, yerr=en.floor_sem, fmt="o-", ms=2, lw=1, capsize=1, label=lab)
    if green is not None:
        ax.plot(green.centres, green.floor_mean, "k:", lw=1, label="isostatic Green function")
    elif green_note:
        ax.plot([], [], "k:", lw=1, label=green_note)
    ax.plot(Xf, ref, "k--", lw=1, label=reference_label or ("Flamant" if first.dim == 2 else "Boussinesq"))
    for (lab, (Xr, pr)), ls in zip((references or {}).items(), ("-", "-.", ":", "--")):
        ax.plot(Xr, pr, color="0.45", ls=ls, lw=1.3, label=lab)
    if lam is not None and np.isfinite(lam) and lam > 0:
        for sg in (-1, 1) if first.dim == 2 else (1,):
            ax.axvline(sg * np.sqrt(lam), color="tab:gray", lw=0.8, ls="-.")
        if cone_legend:
            ax.plot([], [], color="tab:gray", lw=0.8, ls="-.", label=f"mean-field cone ±√λ, λ={lam:.2f}")
    ax.axhline(0, color="0.7", lw=0.5)
    ax.set_xlabel("x / h" if first.dim == 2 else "r / h")
    ax.set_ylabel("floor load  p h / F" if first.dim == 2 else "floor load  p h² / F")
    ax.legend(fontsize=7)
    return ax


def plot_profiles(path, ensembles: dict, *, green=None, lam=None, overwrite=True, title=None, references=None):
    """Floor profiles (mean ± sem) of one or more ensembles with Flamant/Boussinesq, Green function, cone.

    ``ensembles`` maps a label (e.g. ``"mu=0.5"``) to an :class:`Ensemble`; ``green`` is an optional
    :class:`Ensemble` of Green-function responses; ``lam`` the mean-field ``λ`` for the cone markers;
    ``references`` further reference curves (see :func:`draw_floor_profiles`).
    """
    from .plots import _plt, save
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    first = next(iter(ensembles.values()))
    X = first.centres
    Xf = np.linspace(X.min(), X.max(), 400)
    ref = flamant(Xf) if first.dim == 2 else boussinesq(Xf)
    draw_floor_profiles(axes[0], ensembles, green=green, lam=lam, references=references)
    ax = axes[1]
    for fr, prof in first.cuts.items():
        ax.plot(first.centres, prof.mean(axis=0), lw=1, label=f"cut at depth {fr:g} h")
    ax.plot(first.centres, first.floor_mean, "k-", lw=1.2, label="floor")
    ax.plot(Xf, ref, "k--", lw=1)
    ax.set_xlabel("offset / depth")
    ax.set_ylabel("load × depth / F")
    ax.set_title(next(iter(ensembles)), fontsize=8)
    ax.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    save(fig, path, overwrite=overwrite)


# ------------------------------------------------------------------------------------------- experiment
def respond(network: ContactNetwork, n_sources=8, eps=1e-2, direction="vertical", *, height=None,
            method="stiffness", seed=0, bin_width=0.1, x_max=3.0, green=True, progress=None, log=None,
            restart=None, resettle_ftol=None):
    """The whole experiment on one pack: choose sources, measure responses, average, compare references.

    Parameters
    ----------
    network : ContactNetwork
        A static pack with ``k_n``, ``k_t``, ``friction``, ``gravity`` in its metadata.
    method : {"stiffness", "lammps"}
        Stiffness-matrix linear response (one factorisation) or LAMMPS ``fix addforce`` (ground truth).
    green : bool
        Also compute the isostatic Green function of every source (frictionless packs; skipped with a note
        in the summary if the support graph has loops or rattlers).
    resettle_ftol : float, optional
        ``method="lammps"``: the re-settles' static criterion (:func:`lammps_responses`).

    Returns
    -------
    (summary dict, HDF5 tree dict, Ensemble, Ensemble or None)
    """
    if method not in ("stiffness", "lammps"):
        raise InputError(f"--method {method!r}: expected 'stiffness' or 'lammps'")
    if not eps > 0:
        raise InputError(f"--force {eps}: expected ε > 0 (the push in units of the source's weight)")
    sources = choose_sources(network, n_sources, height=height, seed=seed)
    base = network
    t0 = time.perf_counter()
    timing = {}
    if method == "stiffness":
        resp = stiffness_responses(network, sources, eps, direction, progress=progress)
    else:
        sim, base = lammps_session(network, restart=restart, log=log)
        with sim:
            resp = lammps_responses(sim, base, sources, eps, direction, progress=progress, timing=timing,
                                    resettle_ftol=resettle_ftol)
    wall = time.perf_counter() - t0
    ens = ensemble(resp, bin_width=bin_width, x_max=x_max)
    gens, note = None, ""
    fric = float(base.metadata.get("friction", 0.0) or 0.0)
    lam = float("nan")
    if green and fric == 0 and direction == "vertical":
        try:
            from . import isostatic
            lam = meanfield_lambda(base, isostatic.support_graph(base, rule="lowest"))
            ref_net, ref, kept = reference_support(base)
            row = {int(old): new for new, old in enumerate(kept)}
            gr = [green_function_response(ref_net, row[int(s)], r.push, support=ref)
                  for s, r in zip(sources, resp) if int(s) in row]
            gens = ensemble(gr, bin_width=bin_width, x_max=x_max)
            if isinstance(ref, isostatic.LowestBasis):
                note = ("green function from the lowest basis (the pack has no acyclic support graph): "
                        "not zero above the source")
        except Exception as exc:  # noqa: BLE001 -- a reference, not the measurement
            note = f"green function not available: {str(exc).splitlines()[0][:160]}"
    m = ens.metrics
    summary = {"method": method, "direction": direction, "eps": eps, "sources": len(resp),
               "h_mean": m["h"]["value"], "friction": fric, "stiffness": base.metadata.get("stiffness"),
               "linearity": m["linearity"], "contacts_changed": m["contacts_changed"],
               **{k: m[k] for k in PROFILE_METRICS},
               "floor_abs_sum": m["floor_abs_sum"], "floor_sum": m["floor_sum"],
               "above_fraction": m["above_fraction"], "width_exponent": m["width_exponent"],
               "flamant_fwhm_over_h": FLAMANT_FWHM if base.dim == 2 else float("nan"),
               "boussinesq_fwhm_over_h": BOUSSINESQ_FWHM if base.dim == 3 else float("nan"),
               "lambda_meanfield": lam, "wall_time_s": wall}
    if gens is not None:
        for k in [k for k, pm in PROFILE_METRICS.items() if pm.table] + ["floor_abs_sum"]:
            summary[f"green_{k}"] = gens.metrics[k]
    if method == "lammps":   # the re-settles' static criterion (m g): the LAMMPS response's precision
        summary["resettle_ftol"] = float(resettle_ftol if resettle_ftol is not None
                                         else base.metadata.get("ftol", 1e-6))
    if timing:
        summary["resettle_steps_mean"] = float(np.mean(timing["steps"]))
        summary["pack_steps"] = base.metadata.get("lammps_steps")
    if note:
        summary["note"] = note
    tree = to_tree(base, resp, ens, gens, summary)
    return summary, tree, ens, gens


def to_tree(network, responses, ens: Ensemble, gens, summary) -> dict:
    """The HDF5 layout of a response file (``io.write_h5(kind="response")``); see the CLI's ``--help``."""
    ref = flamant(ens.centres) if ens.dim == 2 else boussinesq(ens.centres)
    flat = {}
    for k, v in summary.items():
        if isinstance(v, dict):
            flat[k] = v.get("value", float("nan"))
            flat[k + "_sem"] = v.get("sem", float("nan"))
        elif v is not None:
            flat[k] = v
    tree = {
        "attrs": {"n_grains": network.n_grains, "dim": network.dim,
                  **{f"meta_{k}": v for k, v in network.metadata.items()
                     if k in ("friction", "stiffness", "k_n", "k_t", "gravity", "seed", "protocol", "sides")}},
        "sources": {"row": np.array([r.source for r in responses], np.int64),
                    "id": network.ids[[r.source for r in responses]],
                    "h": np.array([r.h for r in responses]),
                    "push": np.array([r.push for r in responses]),
                    **{k: np.asarray(v) for k, v in ens.per_source.items() if k != "h"}},
        "profile": {"edges": ens.edges, "centres": ens.centres, "floor": ens.floor, "floor_mean": ens.floor_mean,
                    "floor_sem": ens.floor_sem, "reference": ref,
                    "attrs": {"reference": "flamant" if ens.dim == 2 else "boussinesq",
                              "units": "p h / F against x / h (2D); p h^2 / F against r / h (3D)"}},
        "cuts": {f"depth_{fr:g}": {"floor": prof, "attrs": {"depth_fraction": float(fr)}}
                 for fr, prof in ens.cuts.items()},
        "metrics": {"attrs": flat},
    }
    # full per-contact changes (rows of the pack's /contacts and /walls) when every source shares the rows
    if len({len(r.d_normal_forces) for r in responses}) == 1 and len({len(r.d_wall_normal_forces)
                                                                       for r in responses}) == 1:
        tree["response"] = {"d_normal_force": np.array([r.d_normal_forces for r in responses]),
                            "d_wall_normal_force": np.array([r.d_wall_normal_forces for r in responses])}
    if gens is not None:
        tree["green"] = {"floor": gens.floor, "floor_mean": gens.floor_mean, "floor_sem": gens.floor_sem}
    return tree
