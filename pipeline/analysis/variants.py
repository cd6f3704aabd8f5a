"""Analysis variants: the systematic errors of the fitted exponents.

A fitted exponent depends on choices that the paper makes once and does not
vary: the fit window (omega tau0 < 0.3 for G*, s tau0 <= 0.1 for D(s)), the
definition of the distance to jamming (Delta z = z - 4, z - z_iso, or
(p/k)^(1/2)) and which pressures enter. A bootstrap over packings measures
only the statistical error at fixed choices. Here every exponent is refitted
for each combination of a declared list of reasonable choices (the
``[analyses] variants_*`` lists of the config, the first entry of each list
being the main analysis); the largest deviation of a variant from the main
value is the systematic error, added in quadrature to the bootstrap error
(:func:`pipeline.analysis.stats.combine_errors`).

* :func:`variant_grid` expands the lists into the variants (main first);
* :func:`run_variants` refits each variant (without bootstrap) and records the
  values, or the reason a variant failed (failed variants do not enter the
  spread, and the report lists them);
* :func:`with_systematics` puts the combined estimates into the main result.
"""

from __future__ import annotations

import dataclasses
import itertools
import logging

import numpy as np

from pipeline.analysis.stats import combine_errors
from pipeline.errors import JamrheoError

logger = logging.getLogger(__name__)

__all__ = [
    "VariantTable", "variant_grid", "describe_variant", "run_variants", "with_systematics", "fit_with_systematics",
]


def variant_grid(**axes) -> list[dict]:
    """All combinations of the option lists ``axes`` (keyword -> list), the main one (all first entries) first.

    Examples
    --------
    >>> variant_grid(omega_max=[0.3, 0.1], distance=["z-4"])
    [{'omega_max': 0.3, 'distance': 'z-4'}, {'omega_max': 0.1, 'distance': 'z-4'}]
    """
    names = list(axes)
    values = [list(axes[n]) for n in names]
    if any(not v for v in values):
        raise ValueError("every variant axis needs at least one entry")
    return [dict(zip(names, combo)) for combo in itertools.product(*values)]


def describe_variant(options: dict) -> str:
    """A short label of a variant, e.g. ``omega_max=0.1, distance=z-z_iso``.

    Examples
    --------
    >>> describe_variant({"omega_max": 0.1, "pressures": "drop_highest"})
    'omega_max=0.1, pressures=drop_highest'
    """
    return ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}" for k, v in options.items())


@dataclasses.dataclass(frozen=True)
class VariantTable:
    """The values of the fitted quantities over the analysis variants.

    ``options[i]`` is variant ``i`` (``options[0]`` the main analysis),
    ``values[name][i]`` the value of quantity ``name`` (NaN if variant ``i``
    failed, ``reasons[i]`` then says why; "" otherwise).
    """

    options: tuple
    values: dict
    reasons: tuple

    @property
    def labels(self) -> tuple:
        """:func:`describe_variant` of each variant."""
        return tuple(describe_variant(o) for o in self.options)

    @property
    def n_failed(self) -> int:
        """Number of variants whose fit failed."""
        return sum(1 for r in self.reasons if r)

    def spread(self, name) -> tuple:
        """``(min, max)`` of quantity ``name`` over the variants that succeeded."""
        v = np.asarray(self.values[name], float)
        v = v[np.isfinite(v)]
        return (float(v.min()), float(v.max())) if v.size else (float("nan"), float("nan"))


def run_variants(fit, variants, fields, *, main=None) -> VariantTable:
    """Refit every variant and collect the fitted values.

    Parameters
    ----------
    fit : callable
        ``fit(**options) -> result`` (a result dataclass of the analyses).
    variants : list of dict
        The options of each variant (:func:`variant_grid`); ``variants[0]`` is the main analysis.
    fields : dict
        ``{name: attribute}``: the :class:`~pipeline.analysis.stats.Estimate`
        attributes of the result to collect.
    main : result, optional
        The already computed result of ``variants[0]`` (it is not refitted).

    Returns
    -------
    VariantTable
        A variant whose fit raises a :class:`~pipeline.errors.JamrheoError`
        has NaN values and its reason recorded.
    """
    values = {name: np.full(len(variants), np.nan) for name in fields}
    reasons = []
    for i, options in enumerate(variants):
        try:
            res = main if (i == 0 and main is not None) else fit(**options)
        except JamrheoError as exc:
            reasons.append(f"{type(exc).__name__}: {exc}")
            logger.info("variant %s failed: %s", describe_variant(options), exc)
            continue
        reasons.append("")
        for name, attr in fields.items():
            values[name][i] = float(getattr(res, attr).value)
    return VariantTable(tuple(dict(o) for o in variants), values, tuple(reasons))


def with_systematics(result, table: VariantTable, fields):
    """``result`` with each field of ``fields`` ({name: attribute}) replaced by its combined estimate.

    The statistical part is the field's own error (the bootstrap of the main
    analysis), the systematic part the largest deviation of the other
    variants (:func:`pipeline.analysis.stats.combine_errors`). The result
    must be a dataclass with a ``variants`` field, which receives ``table``.
    """
    updates = {attr: combine_errors(getattr(result, attr), np.asarray(table.values[name])[1:])
               for name, attr in fields.items()}
    return dataclasses.replace(result, variants=table, **updates)


def fit_with_systematics(fit, axes, fields, *, variant_options=None, **main_options):
    """The main fit (with ``main_options``, e.g. the bootstrap) and the systematic errors over ``axes``.

    Parameters
    ----------
    fit : callable
        ``fit(**options) -> result`` (e.g. ``functools.partial(collapse_exponents, gstar)``).
    axes : dict
        ``{option: [main value, other values...]}`` (:func:`variant_grid`).
    fields : dict
        ``{name: attribute}`` of the Estimates to combine (:func:`with_systematics`).
    variant_options : dict, optional
        Passed to the variants only (e.g. a coarser optimiser tolerance); by
        default ``n_bootstrap=0`` when the main fit has a bootstrap (their
        spread, not their own errors, is used).
    **main_options
        Passed to the main fit only.

    Returns
    -------
    result
        The main result with combined estimates and its ``variants`` table.
    """
    variants = variant_grid(**axes)
    main = fit(**variants[0], **main_options)
    quiet = ({"n_bootstrap": 0} if "n_bootstrap" in main_options else {}) if variant_options is None \
        else dict(variant_options)
    table = run_variants(lambda **o: fit(**o, **quiet), variants, fields, main=main)
    return with_systematics(main, table, fields)
