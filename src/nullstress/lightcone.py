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

from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["Estimate", "profile_grid", "smooth_profile", "pack_mean_profiles", "profile_statistics",
           "bootstrap_packs", "statistics_with_errors", "depth_exponent", "relative_deviation",
           "crossing_depth", "lstar_estimate", "slope_fit", "stress_ratio", "excess_coordination_bulk",
           "STATISTICS"]

#: The statistics of :func:`profile_statistics`, in order.
STATISTICS = ("x_peak", "dip_index", "peak_width", "width_over_separation", "peak_height")


@dataclass(frozen=True)
class Estimate:
    """A value with its standard error (bootstrap over packs); ``n`` the number of packs."""
    value: float
    sem: float
    n: int

    def as_dict(self):
        return {"value": _f(self.value), "sem": _f(self.sem), "n": int(self.n)}


def _f(x):
    x = float(x)
    return x if np.isfinite(x) else None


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


# ------------------------------------------------------------------------------------------- errors
def bootstrap_packs(fn, n_packs, n_boot=400, seed=0):
    """Bootstrap over packs: ``fn(indices) -> dict of floats`` on the full set and on ``n_boot`` resamples.

    Returns ``{key: Estimate}`` with the value on the full set and the standard deviation of the resampled
    values (finite ones) as the standard error; nan with a single pack.
    """
    if n_packs < 1:
        raise InputError("bootstrap over packs: no packs")
    full = fn(np.arange(n_packs))
    reps = {k: [] for k in full}
    if n_packs > 1:
        rng = np.random.default_rng(seed)
        for _ in range(n_boot):
            r = fn(rng.integers(0, n_packs, n_packs))
            for k in full:
                reps[k].append(r[k])
    out = {}
    for k, v in full.items():
        b = np.asarray(reps[k], float)
        b = b[np.isfinite(b)]
        out[k] = Estimate(float(v), float(b.std(ddof=1)) if len(b) > 1 else float("nan"), n_packs)
    return out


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


def crossing_depth(depths, D, level=1.0) -> float:
    """Depth at which ``D(z)`` first falls below ``level`` going down (log-linear interpolation).

    ``0`` if ``D < level`` already at the shallowest depth (ℓ* below the resolution), ``inf`` if never.
    """
    z, D = np.asarray(depths, float), np.asarray(D, float)
    if D[0] < level:
        return 0.0
    for a in range(len(z) - 1):
        if D[a] >= level > D[a + 1]:
            la, lb = np.log(D[a]), np.log(D[a + 1])
            t = (la - np.log(level)) / (la - lb)
            return float(np.exp(np.log(z[a]) + t * (np.log(z[a + 1]) - np.log(z[a]))))
    return float("inf")


def lstar_estimate(cut_profiles: dict, n_boot=400, seed=0) -> Estimate:
    """ℓ* from single-source cut profiles, bootstrap over packs.

    ``cut_profiles`` maps a depth ``z`` (below the source, mean diameters) to a list over packs of
    ``(n_sources, nX)`` smoothed single-source profiles on that cut (absolute offsets, the same grid at every
    depth is not needed). For a resample of packs: the ensemble mean at each depth, then the root-mean-square
    over sources of :func:`relative_deviation`, then :func:`crossing_depth` of ``D(z) = 1``.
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
        return {"lstar": crossing_depth(zs, D), **{f"D_{z:g}": d for z, d in zip(zs, D)}}
    est = bootstrap_packs(fn, n_packs.pop(), n_boot, seed)
    return est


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
    rattlers) predicts the ratio; the Love stress (:func:`nullstress.stress.love_stress` over
    :func:`nullstress.stress.bulk_region`) measures it. Returns ``{"measured", "lambda", "ratio"}``.
    """
    from . import isostatic, meanfield, stress
    s = stress.love_stress(network, stress.bulk_region(network, margin))
    K = float(s[0, 0] / s[-1, -1])
    net, _ = network.without_rattlers()
    mf = meanfield.mean_field(net, isostatic.support_graph(net, rule="lowest"))
    lam = float(meanfield.axial(mf.tau).lam)
    return {"measured": K, "lambda": lam, "ratio": K / lam if lam else float("nan")}
