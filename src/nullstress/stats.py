"""Estimates with errors: mean ± standard error, the bootstrap over any unit, and power-law fits.

Every mean ± error in the package goes through this module, so that one convention holds everywhere:

* an :class:`Estimate` carries ``value``, ``sem`` (one standard error) and ``n`` (the number of independent
  units it was measured on: seeds, packs, sources);
* a quantity measured on fewer than two units has ``sem = nan`` (never ``None`` or 0): there is no error bar;
* non-finite measurements (``nan``, ``inf``, ``None``: a metric undefined on that unit) are left out, and
  ``n`` counts only the units that were used.

The bootstrap resamples *units* with replacement: the sources of one ensemble, or whole packs when the
packs are the independent draws (sources of one pack share its contact network and are correlated).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

from .errors import InputError

__all__ = ["Estimate", "mean_sem", "bootstrap", "power_law_fit", "PowerLawFit"]


@dataclass(frozen=True)
class Estimate:
    """A measured value with its standard error.

    Attributes
    ----------
    value : float
        The estimate (``nan`` if nothing could be measured).
    sem : float
        One standard error; ``nan`` when there is no error bar (fewer than two units).
    n : int
        Number of independent units behind the estimate.

    Examples
    --------
    >>> e = mean_sem([1.0, 2.0, 3.0, 4.0])
    >>> e.n, round(e.value, 6), round(e.sem, 6)
    (4, 2.5, 0.645497)
    >>> f"{e}"
    '2.5 ± 0.65'
    >>> f"{e:.4g}"
    '2.5 ± 0.65'
    >>> value, sem = e          # unpacks like a (value, sem) pair
    >>> Estimate(float("nan")).format()
    'n/a'
    """

    value: float
    sem: float = math.nan
    n: int = 0

    def __post_init__(self):
        object.__setattr__(self, "value", float(self.value) if self.value is not None else math.nan)
        object.__setattr__(self, "sem", float(self.sem) if self.sem is not None else math.nan)
        object.__setattr__(self, "n", int(self.n))

    def __iter__(self) -> Iterator[float]:
        return iter((self.value, self.sem))

    @property
    def has_error(self) -> bool:
        """True when ``sem`` is a finite number."""
        return math.isfinite(self.sem)

    def format(self, digits: int = 3, sem_digits: int = 2) -> str:
        """``"v ± s"`` with ``digits`` significant digits on the value; ``"v"`` without an error; ``"n/a"``."""
        if not math.isfinite(self.value):
            return "n/a"
        if not self.has_error:
            return f"{self.value:.{digits}g}"
        return f"{self.value:.{digits}g} ± {self.sem:.{sem_digits}g}"

    def __format__(self, spec: str) -> str:
        # ``f"{e:.4g}"``: the spec's precision applies to the value; the error keeps two digits
        if not spec:
            return self.format()
        if not math.isfinite(self.value):
            return "n/a"
        v = format(self.value, spec)
        return v if not self.has_error else f"{v} ± {self.sem:.2g}"

    def __str__(self) -> str:
        return self.format()

    def as_dict(self) -> dict:
        """``{"value", "sem", "n"}`` (plain floats, for JSON and HDF5 attributes)."""
        return {"value": self.value, "sem": self.sem, "n": self.n}


def _finite(values) -> np.ndarray:
    out = []
    for v in values:
        if v is None:
            continue
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise InputError(f"value {v!r}; expected a number (or None / nan for a missing one)") from None
        if math.isfinite(f):
            out.append(f)
    return np.asarray(out, float)


def mean_sem(values) -> Estimate:
    """Mean and standard error of the mean, ``s / √n`` with the unbiased ``s`` (``ddof = 1``).

    Non-finite entries and ``None`` are left out. No usable value gives ``Estimate(nan, nan, 0)``; one value
    gives ``Estimate(v, nan, 1)``.
    """
    a = _finite(values)
    n = len(a)
    if n == 0:
        return Estimate(math.nan, math.nan, 0)
    sem = float(a.std(ddof=1) / math.sqrt(n)) if n > 1 else math.nan
    return Estimate(float(a.mean()), sem, n)


def bootstrap(values_by_unit, statistic: Callable, n_boot: int = 200, seed: int = 0):
    """Bootstrap standard error of ``statistic`` over independent units, resampled with replacement.

    Parameters
    ----------
    values_by_unit : sequence or ndarray
        One entry per unit (a source's profile, a pack's list of measurements, ...). An array is resampled
        along its first axis (``values_by_unit[pick]``); any other sequence as a list ``[units[i] for i in
        pick]``.
    statistic : callable
        ``statistic(sample) -> float`` or ``-> dict[str, float]``, where ``sample`` has the type of
        ``values_by_unit`` (an array, or a list of units).
    n_boot : int
        Number of resamples (each one draws ``n`` units with ``rng.integers(0, n, n)``).
    seed : int
        Seed of ``numpy.random.default_rng``: the same seed gives the same errors.

    Returns
    -------
    Estimate or dict of Estimate
        ``value``: the statistic of all units; ``sem``: the standard deviation (``ddof = 1``) of the finite
        resampled statistics, ``nan`` with fewer than two units or two finite resamples; ``n``: the units.
        A dict statistic gives one :class:`Estimate` per key.
    """
    if not isinstance(n_boot, (int, np.integer)) or n_boot < 0:
        raise InputError(f"n_boot={n_boot!r}; expected an integer >= 0 (the number of resamples)")
    is_array = isinstance(values_by_unit, np.ndarray)
    units = values_by_unit if is_array else list(values_by_unit)
    n = len(units)
    if n == 0:
        raise InputError("bootstrap over no units: expected at least one unit")
    full = statistic(units)
    rng = np.random.default_rng(seed)
    boots = []
    if n > 1:
        for _ in range(n_boot):
            pick = rng.integers(0, n, n)
            boots.append(statistic(units[pick] if is_array else [units[i] for i in pick]))

    def est(value, draws):
        b = np.asarray(draws, float)
        b = b[np.isfinite(b)]
        return Estimate(value, float(b.std(ddof=1)) if len(b) > 1 else math.nan, n)

    if isinstance(full, dict):
        return {k: est(v, [b[k] for b in boots]) for k, v in full.items()}
    return est(full, boots)


# ---------------------------------------------------------------------------------------------- power laws
@dataclass(frozen=True)
class PowerLawFit:
    """``y = A x^β`` fitted in log space. ``cov`` is the covariance of ``(log A, β)``."""

    A: float
    beta: float
    beta_err: float
    logA_err: float
    cov: np.ndarray
    chi2: float
    dof: int

    def __call__(self, x):
        return self.A * np.asarray(x, float) ** self.beta

    @property
    def exponent(self) -> Estimate:
        """``β`` as an :class:`Estimate` (``n``: the number of points)."""
        return Estimate(self.beta, self.beta_err, self.dof + 2)

    def as_dict(self) -> dict:
        return {"A": self.A, "beta": self.beta, "beta_err": self.beta_err, "logA_err": self.logA_err,
                "chi2": self.chi2, "dof": self.dof}


def power_law_fit(x, y, y_err=None, absolute_sigma: bool = True) -> PowerLawFit:
    """Fit ``y = A x^β`` by weighted least squares on ``log y = log A + β log x``.

    Parameters
    ----------
    x, y : (K,) float
        Positive data (e.g. strain ``γ`` and excess coordination ``δZ``); non-positive points are refused.
    y_err : (K,) float, optional
        One-sigma errors on ``y``; in log space they become ``y_err / y``. Without them all points weigh
        the same and the covariance is scaled by the residual variance.
    absolute_sigma : bool
        With ``y_err``: ``True`` takes the errors as absolute (covariance ``(A^T W A)^{-1}``); ``False``
        rescales it by ``chi2 / dof``.

    Returns
    -------
    PowerLawFit
        ``beta_err`` is the square root of the covariance's ``β`` entry.
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    if x.shape != y.shape or x.ndim != 1:
        raise InputError(f"x.shape={x.shape}, y.shape={y.shape}; expected two 1-D arrays of equal length")
    if len(x) < 2 + (y_err is None):
        raise InputError(f"power_law_fit needs at least {2 + (y_err is None)} points; got {len(x)}")
    if np.any(x <= 0) or np.any(y <= 0) or not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise InputError("power_law_fit: x and y must be finite and > 0 (a power law is fitted in log space)")
    X = np.column_stack([np.ones_like(x), np.log(x)])
    ly = np.log(y)
    if y_err is None:
        w = np.ones_like(x)
    else:
        s = np.asarray(y_err, float) / y
        if s.shape != x.shape or np.any(~(s > 0)):
            raise InputError("y_err must have the shape of y and be > 0 everywhere")
        w = 1.0 / s**2
    XtW = X.T * w
    cov = np.linalg.inv(XtW @ X)
    p = cov @ (XtW @ ly)
    r = ly - X @ p
    chi2 = float((w * r**2).sum())
    dof = len(x) - 2
    if y_err is None or not absolute_sigma:
        cov = cov * (chi2 / dof if dof > 0 else np.nan)
    return PowerLawFit(float(np.exp(p[0])), float(p[1]), float(np.sqrt(cov[1, 1])), float(np.sqrt(cov[0, 0])),
                       cov, chi2, dof)
