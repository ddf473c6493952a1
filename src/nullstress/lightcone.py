"""Statistics that tell a light cone from elastic spreading (paper §4.2, §6.3, §6.4).

The paper's decisive experiment (§6.4) pushes one grain and looks at the floor: a null-stress medium
carries the push along the light cone of §4.2 (two peaks at ``x = ±√λ h`` in 2D, nothing above the
source), an elastic one spreads it into one broad peak. Two peaks alone do not decide (anisotropic
elasticity can make two, Otto, Bouchaud, Claudin & Socolar, PRE 67, 031302 (2003)); the scaling with depth
does: along a cone the peak separation grows like ``h`` while each peak broadens more slowly (a ray's
amplitude decays like ``h^(-1/2)``, Head, Tkachenko & Witten, EPJE 6, 99 (2001)), whereas an elastic
profile scales as a whole (``p(x) = F/h f(x/h)``, peak height ``∝ h^(-1)``).

Every statistic here is computed on the **mean profile of a set of packs**, and its error is a bootstrap
**over packs** (each pack's responses, from all its sources, form one unit; the sources of one pack are not
independent). Profiles are smoothed with a Gaussian of fixed absolute width (``smooth``, mean diameters), so
that a sharp ray keeps a fixed width and the peak-height exponent is ``0`` for exact rays, ``-1/2`` for
diffusively broadening rays and ``-1`` for elastic spreading.

Units (as in :mod:`nullstress.response`): ``P(X) = p(x) h / F`` against ``X = x / h``; ``∫ P dX = 1``.

The length ``ℓ*`` (§6.3; Ellenbroek, van Hecke & van Saarloos, PRL 97, 258001 (2006) and PRE 80, 061307
(2009)): a single pack's response is dominated by disorder up to ``ℓ* ∝ 1/Δz``. Here it is the depth below
the source at which a single source's profile on a horizontal cut stops differing from the ensemble-mean
profile on that cut by more than the mean itself (:func:`relative_deviation`, :func:`crossing_depth`),
applied the same way at every kappa.
"""
from __future__ import annotations

import numpy as np

from .errors import InputError
from .stats import Estimate, bootstrap

__all__ = ["Estimate", "profile_grid", "smooth_profile", "pack_mean_profiles", "profile_statistics",
           "bootstrap_packs", "statistics_with_errors", "depth_exponent", "relative_deviation",
           "crossing_depth", "lstar_estimate", "above_share", "slope_fit", "stress_ratio", "excess_coordination_bulk",
           "STATISTICS", "rule_cone", "rule_exponent", "compare_verdict", "DIP_TWO_PEAKS", "CONE_WINDOW",
           "WIDTH_EXPONENT", "HEIGHT_EXPONENT", "RESOLVED", "MIN_RESOLVED_DEPTHS", "profile_resolution",
           "resolved_heights", "gated_exponents", "rule_cone_resolved", "r1_verdict", "SHARE_LEVEL", "POISSON_3D",
           "ring_interior", "ring_testable", "elastic_shares_3d", "r7_height", "r7_at_radius", "rule_share", "r7_verdict", "interior_share", "boussinesq_share"]

#: The statistics of :func:`profile_statistics`, in order.
STATISTICS = ("x_peak", "dip_index", "peak_width", "width_over_separation", "peak_height")


def _f(x):
    x = float(x)
    return x if np.isfinite(x) else None


def _jd(e: Estimate) -> dict:
    """An Estimate as JSON-safe numbers (nan -> None)."""
    return {"value": _f(e.value), "sem": _f(e.sem), "n": int(e.n)}


# ------------------------------------------------------------------------------------------- profiles
def profile_grid(x_max=2.0, n=201) -> np.ndarray:
    """Symmetric grid of ``X = x/h`` on ``[-x_max, x_max]`` with ``n`` (odd) points, 0 included."""
    if n % 2 == 0 or n < 5:
        raise InputError(f"profile grid: n={n}; expected an odd number >= 5 (X = 0 on the grid)")
    return np.linspace(-x_max, x_max, n)


def smooth_profile(offsets, loads, h, X, smooth=0.5, period=None) -> np.ndarray:
    """``P(X) = h Σ_k L_k g(h X - x_k)`` with ``g`` a normalised Gaussian of width ``smooth`` (absolute).

    ``offsets`` (n,) or (n, 1): horizontal positions of the floor (or cut) loads relative to the source;
    ``loads`` (n,) over ``F``. With ``period`` (the box width), periodic images within three widths are added.
    """
    x = np.asarray(offsets, float).reshape(len(loads), -1)[:, 0]
    L = np.asarray(loads, float)
    if not smooth > 0:
        raise InputError(f"smooth={smooth!r}; expected a positive smoothing width (mean diameters)")
    xs = h * np.asarray(X, float)
    shifts = [0.0] if not period else [k * period for k in (-1, 0, 1)]
    out = np.zeros_like(xs)
    for s in shifts:
        dx = xs[:, None] - (x[None, :] + s)
        out += (np.exp(-0.5 * (dx / smooth) ** 2) @ L) / (np.sqrt(2 * np.pi) * smooth)
    return h * out


def pack_mean_profiles(per_pack, X, smooth=0.5, cut=None):
    """``(n_packs, len(X))``: each pack's mean smoothed profile over its responses.

    ``per_pack`` is a list (one entry per pack) of lists of :class:`~nullstress.response.SourceResponse`
    (or any object with ``floor_offsets``, ``floor_loads``, ``h``); with ``cut`` a depth fraction, the
    profile on that cut (depth ``cut h``, in units of that depth) instead of the floor.
    """
    out = []
    for resp in per_pack:
        if not len(resp):
            raise InputError("a pack without responses: every pack needs at least one source")
        rows = []
        for r in resp:
            if cut is None:
                rows.append(smooth_profile(r.floor_offsets, r.floor_loads, r.h, X, smooth))
            else:
                o, L = r.cuts[cut]
                rows.append(smooth_profile(o, L, cut * r.h, X, smooth))
        out.append(np.mean(rows, axis=0))
    return np.array(out)


def _half_crossing(X, P, k, half, step):
    """Position where ``P`` first falls below ``half`` walking from index ``k`` by ``step`` (linear interp)."""
    m = k
    while 0 <= m + step < len(P):
        if P[m + step] < half:
            a, b = m, m + step
            return float(X[a] + (P[a] - half) * (X[b] - X[a]) / (P[a] - P[b]))
        m += step
    return float("nan")


def profile_statistics(X, P, h) -> dict:
    """Light-cone statistics of one mean profile ``P(X)`` (symmetrised ``X -> |X|`` first).

    * ``x_peak``: ``|X|`` of the maximum (parabolic refinement): the cone predicts ``√λ`` (§4.2).
    * ``dip_index``: ``P(0) / P(x_peak)``: 1 for one central peak, 0 for two clean rays.
    * ``peak_width``: full width at half maximum of the peak, in units of ``h`` (for two peaks, between the
      half-maximum points on either side of ``x_peak``; if the dip never falls to half, the peaks merge and
      this is the width of the whole central part).
    * ``width_over_separation``: ``peak_width / (2 x_peak)`` (nan for a central peak).
    * ``peak_height``: ``P(x_peak) / h``, the peak load per unit length per unit force (units 1/d).
    """
    X = np.asarray(X, float)
    P = np.asarray(P, float)
    n0 = len(X) // 2
    if len(X) % 2 == 0 or abs(X[n0]) > 1e-12 * max(1.0, abs(X).max()):
        raise InputError("profile_statistics: expected a symmetric grid with X = 0 at its centre")
    Xs, Ps = X[n0:], 0.5 * (P[n0:] + P[:n0 + 1][::-1])
    nan = float("nan")
    if not np.all(np.isfinite(Ps)) or Ps.max() <= 0:
        return dict.fromkeys(STATISTICS, nan)
    k = int(np.argmax(Ps))
    xk = Xs[k]
    if 0 < k < len(Xs) - 1:
        y0, y1, y2 = Ps[k - 1], Ps[k], Ps[k + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            xk = Xs[k] + 0.5 * (y0 - y2) / den * (Xs[1] - Xs[0])
    pk = Ps[k]
    half = 0.5 * pk
    outer = _half_crossing(Xs, Ps, k, half, +1)
    inner = _half_crossing(Xs, Ps, k, half, -1) if k > 0 else nan
    if k == 0 or not np.isfinite(inner):
        width = 2 * outer                          # one central peak (or merged peaks)
    else:
        width = outer - inner
    wos = width / (2 * xk) if xk > 0 and np.isfinite(width) else nan
    return {"x_peak": float(xk) if k > 0 else 0.0, "dip_index": float(Ps[0] / pk), "peak_width": float(width),
            "width_over_separation": float(wos), "peak_height": float(pk / h)}


def above_share(network, source) -> float:
    """Share of the contacts with both grains above the centre of ``source``: what
    :attr:`SourceResponse.above_fraction` would be if ``|Δf|`` were the same on every contact. The normalised
    fraction above the source is ``above_fraction / above_share`` (0 on a light cone, §4.2: nothing above the
    source changes; 1 if the response ignored the source's position)."""
    v = network.vertical
    y = network.positions[network.pairs, v]
    ys = network.positions[int(source), v]
    n = network.n_contacts
    return float(np.count_nonzero((y[:, 0] > ys) & (y[:, 1] > ys)) / n) if n else float("nan")


def ring_reference(lam, h, edges, smooth=1.0):
    """The positive control of the 3D ring statistics: the mean-field floor ring of §4.2 for ``lam`` under a
    source at height ``h`` (:func:`nullstress.meanfield.floor_profile_3d`, smoothed by a Gaussian of ``smooth``
    mean diameters), averaged over the radial annuli ``edges`` (units of h) like a pack's binned profile.

    Returns ``(binned profile, metrics)`` (:func:`nullstress.response.profile_metrics`, ``dim=3``): its
    ``peaks_over_h`` is where a pack with an exact ring smeared over ``smooth`` would put its peak, which is
    outside ``√λ`` by about one smoothing width (0.95 against 0.78 at h = 4 d, smooth = 1 d).
    """
    from .meanfield import floor_profile_3d
    from .response import profile_metrics
    e = np.asarray(edges, float)
    if not (np.isfinite(lam) and lam > 0 and h > 0 and smooth > 0):
        raise InputError(f"ring_reference: lam={lam!r}, h={h!r}, smooth={smooth!r}; expected positive numbers")
    out = []
    for a, b in zip(e[:-1], e[1:]):
        r = np.linspace(a, b, 41)
        p = floor_profile_3d(float(lam), 1.0, r, smooth / h)
        out.append(np.trapezoid(p * 2 * np.pi * r, r) / (np.pi * (b * b - a * a)))
    prof = np.array(out)
    return prof, profile_metrics(0.5 * (e[1:] + e[:-1]), prof, 3)


# ------------------------------------------------------------------------------------------- errors
def bootstrap_packs(fn, n_packs, n_boot=400, seed=0):
    """Bootstrap over packs (:func:`nullstress.stats.bootstrap` over the pack indices): ``fn(indices) -> dict
    of floats`` on the full set and on ``n_boot`` resamples; ``{key: Estimate}`` (sem nan with one pack)."""
    if n_packs < 1:
        raise InputError("bootstrap over packs: no packs")
    return bootstrap(np.arange(n_packs), fn, n_boot, seed)


def statistics_with_errors(X, profiles, h, n_boot=400, seed=0) -> dict:
    """:func:`profile_statistics` of the mean of ``profiles`` (n_packs, nX), bootstrap over packs."""
    profiles = np.asarray(profiles, float)
    return bootstrap_packs(lambda idx: profile_statistics(X, profiles[idx].mean(axis=0), h),
                           len(profiles), n_boot, seed)


def slope_fit(x, y):
    """Least-squares slope of ``log y`` against ``log x`` (finite positive points; nan with fewer than 2)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y) & (x > 0) & (y > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(x[ok]), np.log(y[ok]), 1)[0])


def depth_exponent(X, profiles_by_h: dict, key: str, n_boot=400, seed=0) -> Estimate:
    """Exponent ``a`` of ``statistic ∝ h^a`` across depths, error by bootstrap over packs.

    ``profiles_by_h`` maps ``h -> (n_packs, nX)``; the packs (rows) must be the same at every ``h`` (sources
    at several heights of the same packs), so one resample of packs is used at every depth.
    """
    hs = sorted(profiles_by_h)
    n = {len(profiles_by_h[h]) for h in hs}
    if len(n) != 1:
        raise InputError(f"depth_exponent: the same packs are needed at every depth; got pack counts {sorted(n)}")

    def fn(idx):
        vals = [profile_statistics(X, profiles_by_h[h][idx].mean(axis=0), h)[key] for h in hs]
        return {"a": slope_fit(hs, vals)}
    return bootstrap_packs(fn, n.pop(), n_boot, seed)["a"]


# ------------------------------------------------------------------------------------------- ℓ*
def relative_deviation(single, mean) -> np.ndarray:
    """``‖p_s − p̄‖₂ / ‖p̄‖₂`` for each row of ``single`` (n, nX) against ``mean`` (nX,)."""
    single = np.asarray(single, float)
    mean = np.asarray(mean, float)
    nm = np.linalg.norm(mean)
    if nm == 0:
        return np.full(len(single), np.inf)
    return np.linalg.norm(single - mean[None, :], axis=1) / nm


def crossing_depth(depths, D, level=1.0, last=False) -> float:
    """Depth at which ``D(z)`` falls below ``level`` going down (log-linear interpolation).

    ``last=False``: the first such fall; ``0`` if ``D < level`` already at the shallowest depth (ℓ* below the
    resolution). ``last=True``: the fall after the deepest depth with ``D >= level``, i.e. the depth beyond which
    D stays below ``level``; ``0`` if D is below ``level`` at every depth. Both give ``inf`` if D never falls
    below ``level``, and agree when D crosses once. They differ where D starts near ``level`` and rises first
    (the rigidity_length study's kappa = 1e3 packs: D(1 d) = 1.05, then 1.7 at 5 d): there a resample with
    D(1 d) < 1 gives the first crossing 0.
    """
    z, D = np.asarray(depths, float), np.asarray(D, float)

    def interp(a):
        la, lb = np.log(D[a]), np.log(D[a + 1])
        t = (la - np.log(level)) / (la - lb)
        return float(np.exp(np.log(z[a]) + t * (np.log(z[a + 1]) - np.log(z[a]))))
    if last:
        above = np.flatnonzero(D >= level)
        if not len(above):
            return 0.0
        return float("inf") if above[-1] == len(D) - 1 else interp(int(above[-1]))
    if D[0] < level:
        return 0.0
    for a in range(len(z) - 1):
        if D[a] >= level > D[a + 1]:
            return interp(a)
    return float("inf")


def lstar_estimate(cut_profiles: dict, n_boot=400, seed=0, last=False) -> Estimate:
    """ℓ* from single-source cut profiles, bootstrap over packs.

    ``cut_profiles`` maps a depth ``z`` (below the source, mean diameters) to a list over packs of
    ``(n_sources, nX)`` smoothed single-source profiles on that cut (absolute offsets, the same grid at every
    depth is not needed). For a resample of packs: the ensemble mean at each depth, then the root-mean-square
    over sources of :func:`relative_deviation`, then :func:`crossing_depth` of ``D(z) = 1`` (its first or, with
    ``last``, its last fall through 1). Both are returned, as ``lstar`` (the one asked for) and ``lstar_other``.
    """
    zs = sorted(cut_profiles)
    n_packs = {len(cut_profiles[z]) for z in zs}
    if len(n_packs) != 1:
        raise InputError("lstar_estimate: the same packs are needed at every depth")

    def fn(idx):
        D = []
        for z in zs:
            rows = np.concatenate([cut_profiles[z][i] for i in idx])
            D.append(float(np.sqrt(np.mean(relative_deviation(rows, rows.mean(axis=0)) ** 2))))
        return {"lstar": crossing_depth(zs, D, last=last), "lstar_other": crossing_depth(zs, D, last=not last),
                **{f"D_{z:g}": d for z, d in zip(zs, D)}}
    est = bootstrap_packs(fn, n_packs.pop(), n_boot, seed)
    return est


def lstar_depth_fractions(h, depths) -> tuple:
    """The cut fractions ``z/h`` a source at height ``h`` needs for ℓ* at the cut ``depths`` (those above the
    floor) and the usual quarter cuts (``response.stiffness_responses(depth_fractions=...)``)."""
    return tuple(sorted({float(z / h) for z in depths if z < h} | {0.25, 0.5, 0.75}))


def cut_profiles(per_pack, depths, smooth, X, frac=0.1) -> dict:
    """``z -> [(n_src, nX) per pack]``: smoothed single-source cut profiles at depth ``z`` below each source.

    ``per_pack``: one list of :class:`~nullstress.response.SourceResponse` per pack (with ``cuts`` at the
    fractions of :func:`lstar_depth_fractions`). Each profile is in units of the cut depth (``X = x/z``) and
    coarse-grained at ``max(smooth, frac z)``: at a fixed absolute width the norm of uncorrelated grain-scale
    noise grows like √z against a smooth mean by construction. A depth is kept only if every pack has it.
    """
    out = {}
    for z in depths:
        rows = []
        for R in per_pack:
            if not z < R[0].h:
                continue
            pr = []
            for r in R:
                key = min(r.cuts, key=lambda k: abs(k - z / r.h))
                if abs(key * r.h - z) > 0.25 * z + 0.3:
                    continue
                o, L = r.cuts[key]
                pr.append(smooth_profile(o, L, key * r.h, X, max(smooth, frac * z)))
            if pr:
                rows.append(np.array(pr))
        if len(rows) == len(per_pack):
            out[float(z)] = rows
    return out


def lstar_profile_sets(per_pack, depths, smooth=0.5, frac=0.1, X=None) -> dict:
    """The single-source profiles ℓ* is measured on, ``{z: [(n_sources, nX) per pack]}`` (the input of
    :func:`lstar_estimate`): :func:`cut_profiles` at the cut ``depths`` above the shallowest source's floor, and
    the floor itself (depth = the mean source height, the floor profiles of the same sources); a depth that
    some pack lacks is left out."""
    X = profile_grid(3.0, 301) if X is None else X
    hs = [r.h for R in per_pack for r in R]
    cp = cut_profiles(per_pack, [z for z in depths if z < min(hs)], smooth, X, frac)
    cp[float(np.mean(hs))] = [np.array([smooth_profile(r.floor_offsets, r.floor_loads, r.h, X, max(smooth, frac * r.h))
                                        for r in R]) for R in per_pack]
    return {z: v for z, v in cp.items() if len(v) == len(per_pack)}


def lstar_from_responses(per_pack, depths, smooth=0.5, frac=0.1, X=None, n_boot=400, seed=0, last=False):
    """ℓ* of one set of packs: :func:`lstar_profile_sets` (the cuts below the sources and the floor), then
    :func:`lstar_estimate`, bootstrap over packs.

    Returns ``(Estimate of ℓ*, {z: Estimate of D(z)}, Estimate of ℓ* by the other definition)``; ``last``: ℓ*
    is the last fall of D through 1, else the first (:func:`crossing_depth`).
    """
    cp = lstar_profile_sets(per_pack, depths, smooth, frac, X)
    est = lstar_estimate(cp, n_boot, seed, last=last)
    return est["lstar"], {z: est[f"D_{z:g}"] for z in sorted(cp)}, est["lstar_other"]


def lstar_slope(inv_dz, lstars):
    """Slope of log ℓ* against log(1/δZ) over kappa (rule R4) and its error: the bootstrap sems of log ℓ*
    (independent packs per kappa) propagated through the least-squares fit. ``(nan, nan)``-safe: the error is
    nan unless every ℓ* is finite and positive and there are at least two kappa."""
    lv = np.array([e.value for e in lstars], float)
    with np.errstate(invalid="ignore", divide="ignore"):
        se = np.array([e.sem / e.value if np.isfinite(e.value) and e.value > 0 else np.nan for e in lstars], float)
    s = slope_fit(inv_dz, lv)
    x = np.log(np.asarray(inv_dz, float))
    if len(x) < 2 or not (np.all(np.isfinite(se)) and np.all(np.isfinite(lv)) and lv.min() > 0):
        return s, float("nan")
    w = x - x.mean()
    return s, float(np.sqrt(np.sum((w / np.sum(w ** 2)) ** 2 * se ** 2)))


# ------------------------------------------------------------------------------------------- bulk
def excess_coordination_bulk(network, margin=3.0) -> float:
    """``δZ = Z_bulk − 2d``: mean contacts (walls included) of the bulk grains after removing rattlers
    (grains with fewer than ``d + 1`` contacts, repeatedly; :meth:`ContactNetwork.without_rattlers`)."""
    net, _ = network.without_rattlers()
    b = net.bulk_mask(margin)
    if b.sum() < 4:
        raise InputError(f"excess coordination: fewer than 4 bulk grains at margin {margin:g} d")
    return float(net.coordination()[b].mean() - 2 * net.dim)


def stress_ratio(network, margin=3.0) -> dict:
    """The constitutive test of §4.2 on one pack: ``σxx/σyy`` of the bulk Love stress against ``λ = τ^011/τ^000``.

    The null-stress law with axial symmetry fixes ``σ^ab = λ δ^ab σ^00`` (§4.2) from the geometry alone:
    the pack's own ``τ`` (:mod:`nullstress.meanfield`, the §6.1 ``lowest`` support rule on the pack without
    rattlers; grains with fewer than ``d`` contacts in a frictional pack) predicts the ratio; the Love stress (:func:`nullstress.stress.love_stress` over
    :func:`nullstress.stress.bulk_region`) measures it. Returns ``{"measured", "lambda", "ratio"}``.
    """
    from . import isostatic, meanfield, stress
    s = stress.love_stress(network, stress.bulk_region(network, margin))
    K = float(s[0, 0] / s[-1, -1])
    # frictional grains can rest on d contacts; removing those as rattlers would empty the pack
    mu = float(network.metadata.get("friction", 0.0) or 0.0)
    net, _ = network.without_rattlers(None if mu == 0 else network.dim)
    mf = meanfield.mean_field(net, isostatic.support_graph(net, rule="lowest"))
    lam = float(meanfield.axial(mf.tau).lam)
    return {"measured": K, "lambda": lam, "ratio": K / lam if lam else float("nan")}


# ------------------------------------------------------------------------------------------- verdict rules
#: Thresholds of the verdict rules (studies/light_cone/README.md "Verdict rules", stated before the full run).
DIP_TWO_PEAKS = 0.75          # R1: two peaks if dip index + 3 sem is below this (elastic layers: exactly 1)
CONE_WINDOW = 0.15            # R1: |x_peak / (√λ h) - 1| window; the whole ±2 sem interval must lie inside
WIDTH_EXPONENT = -0.25        # R2: hyperbolic if the exponent of (peak width / h) + 3 sem is below this
HEIGHT_EXPONENT = -0.75       # R3: ray-like if the peak-height exponent - 3 sem is above this (elastic: -1)


#: The resolution gate of R1-R3 (README "Verdict rules", stated before the 6-pack run at kappa 1e5 and 1e6): a
#: depth h enters a rule only if the mean profile over packs is resolved there, its relative standard error
#: :func:`profile_resolution` below RESOLVED; R2 and R3 need at least MIN_RESOLVED_DEPTHS such depths.
RESOLVED = 0.25
MIN_RESOLVED_DEPTHS = 3


def _sem(e):
    return e.sem if np.isfinite(e.sem) else 0.0


def rule_ring(ring_index: Estimate, r_peak: Estimate, r_ring, r_ring_sem=0.0):
    """Rule R6 (3D ring) at one height: ``(ring, against, r_peak / r_ring, its sem)``.

    A ring if ``ring index + 3 sem < DIP_TWO_PEAKS`` and ``r_peak/r_ring ± 2 sem`` lies inside
    ``1 ± CONE_WINDOW``; against if ``ring index − 3 sem > DIP_TWO_PEAKS`` or that interval lies wholly outside.
    ``r_ring`` is the positive control's peak radius (:func:`ring_reference`), not bare √λ.
    """
    ri, rp = ring_index, r_peak
    r = rp.value / r_ring if r_ring else float("nan")
    rse = float(np.hypot(_sem(rp) / r_ring, rp.value * r_ring_sem / r_ring ** 2)) if r_ring else float("nan")
    ring = ri.value + 3 * _sem(ri) < DIP_TWO_PEAKS and np.isfinite(r) and abs(r - 1) + 2 * rse < CONE_WINDOW
    against = ri.value - 3 * _sem(ri) > DIP_TWO_PEAKS or not (np.isfinite(r) and abs(r - 1) - 2 * rse <= CONE_WINDOW)
    return bool(ring), bool(against), r, rse


def boussinesq_share(r_in: float) -> float:
    """Share of a point load on a half-space surface (Boussinesq) that lands within ``r < r_in`` (units of the
    depth h): ``1 − (1 + r_in²)^(−3/2)``."""
    return float(1.0 - (1.0 + float(r_in) ** 2) ** -1.5)


def interior_edge(edges, r_in: float) -> float:
    """The outer edge of the last annulus of ``edges`` within ``r_in``: where :func:`interior_share` stops."""
    e = np.asarray(edges, float)[1:]
    inside = e[e <= float(r_in) * (1 + 1e-9)]
    if not len(inside):
        raise InputError(f"interior_share: no annulus of the edges lies within r_in = {float(r_in):g}")
    return float(inside.max())


def interior_share(profiles, edges, r_in: float, n_boot: int = 1000, seed: int = 0) -> Estimate:
    """The signed share of the push that lands on the floor within ``r < r_in`` (units of h), from radial load
    densities ``profiles`` (n_packs, n_annuli; ``p h² / F`` on the annuli ``edges``, as ``response.bin_profile``
    gives), over the annuli whose outer edge is within ``r_in``: the mean over packs, bootstrap over packs.

    Rule R7's statistic (:func:`r7_height`; README of studies/light_cone): the mean-field ring of §4.2 puts a
    negative load inside its radius, an elastic layer a positive one; unlike the ring index (first annulus over
    the maximum), it integrates over annuli, so a few noisy inner annuli do not decide it.
    """
    L = _interior_loads(profiles, edges, r_in)
    return bootstrap_packs(lambda idx: {"s": float(L[idx].mean(0).sum())}, len(L), n_boot, seed)["s"]


def _interior_loads(profiles, edges, r_in) -> np.ndarray:
    """(n_packs, n_inner): each pack's load on each annulus within ``r_in`` (density times area)."""
    P = np.asarray(profiles, float)
    e = np.asarray(edges, float)
    if P.ndim != 2 or P.shape[1] != len(e) - 1 or not len(P):
        raise InputError(f"interior_share: expected (n_packs, {len(e) - 1}) profiles on {len(e)} edges, "
                         f"got shape {P.shape}")
    inside = e[1:] <= interior_edge(e, r_in) * (1 + 1e-12)
    return P[:, inside] * (np.pi * (e[1:] ** 2 - e[:-1] ** 2))[inside]


def ring_testable(metrics) -> bool:
    """Whether a smoothed mean-field ring (``ring_reference``'s metrics) is a ring at all: a peak off the axis
    and a ring index below :data:`DIP_TWO_PEAKS` (at h of about a grain diameter it is one central peak, and
    that h cannot test a ring; R6 and R7)."""
    return bool(metrics["peaks_over_h"] > 0 and metrics["two_peak_index"] < DIP_TWO_PEAKS)


#: R7 (3D ring by the interior share): the threshold is this fraction of the least elastic layer's share.
SHARE_LEVEL = 0.5
#: R7's elastic references: Poisson ratios of the axisymmetric layer (each with a stick and a slip floor).
POISSON_3D = (0.1, 0.2, 0.3, 0.45)


def ring_interior(lam, h, edges, smooth=1.0):
    """R7's interior of a 3D profile at height ``h`` for a pack of ``lam``: ``(r_in, r_edge, mean-field share)``,
    with ``r_in`` half the positive control's peak radius (:func:`ring_reference`), ``r_edge`` the outer edge
    of the last annulus within it (:func:`interior_edge`) and the smoothed mean-field ring's own interior share;
    ``None`` where the smoothed ring is itself no ring (h of about a grain diameter, as for R6) or its interior
    holds no annulus."""
    pmf, mf = ring_reference(lam, h, edges, smooth)
    r_in = 0.5 * mf["peaks_over_h"]
    if not (ring_testable(mf) and r_in >= np.asarray(edges, float)[1]):
        return None
    return float(r_in), interior_edge(edges, r_in), float(_interior_loads(pmf[None, :], edges, r_in).sum())


def elastic_shares_3d(height, h, radius, r_edge, poissons=POISSON_3D, floors=("stick", "slip"), cell=0.5) -> dict:
    """R7's negative controls: the interior share (floor load within ``r < r_edge`` h, over F) of the
    axisymmetric elastic layer (:func:`nullstress.elastic.axisymmetric_layer_response`) of height ``height``
    and radius ``radius`` (d) under a point force at ``h``, for each Poisson ratio and floor:
    ``{"ν=0.1 stick": share, ...}``."""
    from .elastic import axisymmetric_layer_response
    e = np.linspace(0.0, float(r_edge), max(2, int(round(float(r_edge) / 0.05))) + 1)
    out = {}
    for fl in floors:
        for nu in poissons:
            r = axisymmetric_layer_response(height, h, radius, poisson=nu, floor=fl, cell=cell)
            out[f"ν={nu:g} {fl}"] = float(np.sum(r.floor_profile(e) * np.pi * np.diff(e ** 2)))
    return out


def rule_share(share: Estimate, threshold: float) -> str:
    """Rule R7 at one height: ``"ring"`` if ``share + 3 sem < threshold``, ``"elastic"`` if ``share − 3 sem >
    threshold``, ``"undecided"`` otherwise (also for a non-finite share or sem)."""
    v, se = float(share.value), float(share.sem)
    if not (np.isfinite(v) and np.isfinite(se) and np.isfinite(threshold)):
        return "undecided"
    if v + 3 * se < threshold:
        return "ring"
    if v - 3 * se > threshold:
        return "elastic"
    return "undecided"


def r7_verdict(outcomes) -> str:
    """Rule R7 over heights (``outcomes``: :func:`rule_share`'s words, one per height): ``"supported"`` if a
    ring at one height at least and elastic at none, ``"not supported"`` if elastic at one at least and a ring
    at none, ``"partly"`` if both occur and every ring height lies below every elastic one (``outcomes`` in
    increasing h; §6.3's crossover), else ``"inconclusive"``."""
    o = list(outcomes)
    ring = [i for i, w in enumerate(o) if w == "ring"]
    el = [i for i, w in enumerate(o) if w == "elastic"]
    if ring and not el:
        return "supported"
    if el and not ring:
        return "not supported"
    if ring and el and max(ring) < min(el):
        return "partly"
    return "inconclusive"


def r7_height(profiles, edges, lam, h, height, radius, n_boot=1000, seed=0) -> dict:
    """Rule R7 at one height (README of studies/light_cone): the interior share of ``profiles`` (n_packs,
    n_annuli; ``p h² / F`` on the radial ``edges``, units of h) within half the smoothed mean-field ring's radius
    for ``lam`` (:func:`ring_interior`), against :data:`SHARE_LEVEL` times the least elastic layer's share
    (:func:`elastic_shares_3d`: a layer of ``height`` and ``radius``, d, source at ``h``, d).

    Returns ``{"r_in", "r_edge", "share" (Estimate, bootstrap over packs), "meanfield", "boussinesq",
    "elastic" (per case), "threshold", "outcome"}`` (``outcome``: :func:`rule_share`'s word, or
    ``"untestable"`` where the smoothed mean-field ring is itself no ring, h of about a grain diameter)."""
    ri = ring_interior(lam, h, edges)
    if ri is None:      # h cannot test a ring (as for R6)
        nan = float("nan")
        return {"r_in": nan, "r_edge": nan, "share": Estimate(nan, nan, len(profiles)), "meanfield": nan,
                "boussinesq": nan, "elastic": {}, "threshold": nan, "outcome": "untestable"}
    r_in, r_edge, s_mf = ri
    return {"r_in": r_in, **r7_at_radius(profiles, edges, r_in, h, height, radius, n_boot, seed), "meanfield": s_mf,
            "boussinesq": boussinesq_share(r_edge)}


def r7_at_radius(profiles, edges, r_in, h, height, radius, n_boot=1000, seed=0) -> dict:
    """Rule R7's test of ``profiles`` (as :func:`r7_height`) with the interior out to a given ``r_in`` (units of
    h) instead of the one a λ sets: ``{"r_edge", "share" (Estimate, bootstrap over packs), "elastic" (per case),
    "threshold", "outcome"}``."""
    r_edge = interior_edge(edges, r_in)
    S = interior_share(profiles, edges, r_in, n_boot, seed)
    el = elastic_shares_3d(height, h, radius, r_edge)
    T = SHARE_LEVEL * min(el.values())
    return {"r_edge": r_edge, "share": S, "elastic": el, "threshold": float(T), "outcome": rule_share(S, T)}


def profile_resolution(profiles) -> float:
    """``E = ‖s‖₂ / ‖p̄‖₂``: the relative standard error of the mean over packs of ``profiles`` (n_packs, nX),
    with ``s`` the pointwise standard error of the mean over packs, ``std(ddof=1) / √n``.

    ``E`` is what the ensemble leaves unknown of the mean profile: a statistic of the mean profile (a peak's
    position, width or height) means something only where ``E`` is well below 1; where the mean is dominated
    by what its packs do not share, the highest "peak" is a noise spike. Sources of one pack are averaged
    before (one profile per pack), so ``E`` counts independent packs only. ``0`` for one profile: an exact
    arm (the crystal, the finite-element layer), which has nothing to average.
    """
    P = np.asarray(profiles, float)
    if P.ndim != 2 or len(P) < 1:
        raise InputError(f"profile_resolution: expected (n_packs, nX) profiles, got shape {P.shape}")
    if len(P) == 1:
        return 0.0
    m = P.mean(axis=0)
    nm = np.linalg.norm(m)
    if nm == 0:
        return float("inf")
    return float(np.linalg.norm(P.std(axis=0, ddof=1) / np.sqrt(len(P))) / nm)


def resolved_heights(profiles_by_h: dict) -> list:
    """The heights of ``profiles_by_h`` (``h -> (n_packs, nX)``) whose mean profile passes the gate
    (:func:`profile_resolution` < :data:`RESOLVED`), in increasing order."""
    return [h for h in sorted(profiles_by_h) if profile_resolution(profiles_by_h[h]) < RESOLVED]


def rule_cone(stats: dict, sqrt_lambda, sqrt_lambda_sem=0.0):
    """Rule R1 at one height: ``(on_cone, against, ratio, ratio_sem)``.

    ``stats`` is :func:`statistics_with_errors` output. On the cone: dip index + 3 sem < :data:`DIP_TWO_PEAKS`
    and ``x_peak/(√λ h) ± 2 sem`` inside ``1 ± CONE_WINDOW``. Against: dip - 3 sem above the threshold, or
    that interval wholly outside the window (or no √λ).
    """
    d, xp = stats["dip_index"], stats["x_peak"]
    two = d.value + 3 * _sem(d) < DIP_TWO_PEAKS
    one = d.value - 3 * _sem(d) > DIP_TWO_PEAKS
    sl, ss = float(sqrt_lambda), float(sqrt_lambda_sem or 0.0)
    if np.isfinite(sl) and sl > 0:
        r = xp.value / sl
        rse = float(np.hypot(_sem(xp) / sl, xp.value * ss / sl**2))
        inside = abs(r - 1) + 2 * rse < CONE_WINDOW
        outside = abs(r - 1) - 2 * rse > CONE_WINDOW
    else:
        r, rse, inside, outside = float("nan"), float("nan"), False, True
    return bool(two and inside), bool(one or outside), float(r), rse


def gated_exponents(X, profiles_by_h: dict, n_boot=400, seed=0):
    """R2's and R3's exponents (:func:`depth_exponent` of ``peak_width`` and ``peak_height``) over the resolved
    heights only: ``(width, height, resolved heights)``; both ``None`` with fewer than
    :data:`MIN_RESOLVED_DEPTHS` resolved heights."""
    good = resolved_heights(profiles_by_h)
    if len(good) < MIN_RESOLVED_DEPTHS:
        return None, None, good
    sub = {h: profiles_by_h[h] for h in good}
    return (depth_exponent(X, sub, "peak_width", n_boot, seed), depth_exponent(X, sub, "peak_height", n_boot, seed),
            good)


def rule_cone_resolved(stats: dict, resolution: float, sqrt_lambda, sqrt_lambda_sem=0.0):
    """:func:`rule_cone` under the gate: neither on the cone nor against where ``resolution`` (the height's
    :func:`profile_resolution`) is not below :data:`RESOLVED`."""
    on, against, r, rse = rule_cone(stats, sqrt_lambda, sqrt_lambda_sem)
    if not resolution < RESOLVED:
        on = against = False
    return on, against, r, rse


def r1_verdict(outcomes) -> str:
    """Rule R1 over the heights: ``outcomes`` is ``[(on, against, resolution)]`` per height. Over the resolved
    heights (at least :data:`MIN_RESOLVED_DEPTHS`): ``"supported"`` if on the cone at every one, ``"not
    supported"`` if against at every one, ``"partly"`` if on the cone at some, else ``"inconclusive"``."""
    res = [(on, against) for on, against, e in outcomes if e < RESOLVED]
    if len(res) < MIN_RESOLVED_DEPTHS:
        return "inconclusive"
    if all(on for on, _ in res):
        return "supported"
    if all(against for _, against in res):
        return "not supported"
    return "partly" if any(on for on, _ in res) else "inconclusive"


def rule_exponent(est: Estimate | None, threshold: float, cone_below: bool) -> str:
    """Rules R2/R3: ``"cone"`` if the 3-sem interval is on the cone side of ``threshold``, ``"elastic"`` if on
    the other side, ``"undecided"`` otherwise (also for ``None``: an exponent the resolution gate left
    without :data:`MIN_RESOLVED_DEPTHS` depths). ``cone_below``: the cone side is below (R2) or above (R3)."""
    if est is None:
        return "undecided"
    lo, hi = est.value - 3 * _sem(est), est.value + 3 * _sem(est)
    if not np.isfinite(est.value):
        return "undecided"
    if (hi < threshold) if cone_below else (lo > threshold):
        return "cone"
    if (lo > threshold) if cone_below else (hi < threshold):
        return "elastic"
    return "undecided"


def compare_verdict(networks, heights=(2.0, 4.0, 8.0), sources=16, smooth=0.5, x_max=2.0, n_boot=200,
                    seed=0) -> dict:
    """The light-cone verdict (rules R1-R3) for a set of 2D packs, sized for ``nullstress compare``.

    ``networks``: the packs of one kind (e.g. one friction), each a unit of the bootstrap. On every pack,
    ``sources`` stiffness-matrix responses per height; mean profiles, :func:`statistics_with_errors`, depth
    exponents of the peak width and height; √λ per pack from :func:`stress_ratio`. Returns a dict with
    ``heights`` (per h: x_peak, dip index, R1), ``width_exponent``, ``height_exponent`` (Estimates as dicts),
    ``sqrt_lambda``, the three rule outcomes, ``verdict`` (``"light cone"`` if R1 holds at every h and R2 and
    R3 say cone, ``"elastic"`` if R1 is against at every h and R2 and R3 say elastic, else ``"undecided"``)
    and a one-line ``summary``.
    """
    from . import response as rs
    from . import stiffness
    nets = list(networks)
    if not nets:
        raise InputError("compare_verdict: no packs")
    if any(n.dim != 2 for n in nets):
        raise InputError("compare_verdict: 2D packs only (the 3D ring uses radial profiles)")
    X = profile_grid(x_max, int(round(x_max * 100)) * 2 + 1)
    per_h = {}
    Ks = [stiffness.build(n) for n in nets]  # one matrix (and factorisation) per pack for every height
    for h in heights:
        packs = [rs.stiffness_responses(n, rs.choose_sources(n, sources, height=h, seed=seed), matrix=K)
                 for n, K in zip(nets, Ks)]
        hm = float(np.mean([r.h for R in packs for r in R]))
        per_h[hm] = pack_mean_profiles(packs, X, smooth)
    lam = np.array([stress_ratio(n)["lambda"] for n in nets])
    sl = np.sqrt(lam[np.isfinite(lam)])
    sqrt_lam = (float(sl.mean()) if len(sl) else float("nan"),
                float(sl.std(ddof=1) / np.sqrt(len(sl))) if len(sl) > 1 else 0.0)
    rows, r1 = [], []
    for h, prof in sorted(per_h.items()):
        st = statistics_with_errors(X, prof, h, n_boot, seed)
        E = profile_resolution(prof)    # the gate: an unresolved mean profile decides nothing
        on, against, r, rse = rule_cone_resolved(st, E, *sqrt_lam)
        r1.append((on, against, E))
        rows.append({"h": h, "x_peak": _jd(st["x_peak"]), "dip_index": _jd(st["dip_index"]),
                     "peak_height": _jd(st["peak_height"]), "x_peak_over_sqrt_lambda": [_f(r), _f(rse)],
                     "resolution": _f(E),
                     "R1": ("on the cone" if on else ("against" if against else "undecided")) if E < RESOLVED
                     else "unresolved"})
    we, he, good = gated_exponents(X, per_h, n_boot, seed)
    r2 = rule_exponent(we, WIDTH_EXPONENT, True)
    r3 = rule_exponent(he, HEIGHT_EXPONENT, False)
    v1 = r1_verdict(r1)                 # over the resolved heights, as the study decides R1
    if v1 == "supported" and r2 == "cone" and r3 == "cone":
        verdict = "light cone"
    elif v1 == "not supported" and r2 == "elastic" and r3 == "elastic":
        verdict = "elastic"
    else:
        verdict = "undecided"
    dips = ", ".join(f"{row['dip_index']['value']:.2f}" for row in rows)
    def ex(e, r):
        return f"{e.value:.2f} ± {_sem(e):.2f} ({r})" if e is not None else \
            f"n/a ({len(good)} of {len(per_h)} depths resolved: {r})"
    summary = (f"light-cone rules over {len(nets)} packs, h = {', '.join(f'{h:.1f}' for h in sorted(per_h))}: "
               f"dip index {dips}; width exponent {ex(we, r2)}, height exponent {ex(he, r3)}: {verdict}")
    return {"heights": rows, "width_exponent": _jd(we) if we is not None else None,
            "height_exponent": _jd(he) if he is not None else None, "resolved_heights": good,
            "sqrt_lambda": list(sqrt_lam), "R1": [row["R1"] for row in rows], "R2": r2, "R3": r3,
            "verdict": verdict, "summary": summary, "n_packs": len(nets)}
