r"""What counts as a contact: Delta z against the contact threshold, and the weakest contacts and gaps.

Near jamming Delta z is a small difference of two large numbers (z and z_c = 2d: 4 for
disks, 6 for spheres), so it depends on how many weak contacts the packing has. The rule of the
datasets is: a contact is an overlap delta_ij = rho_i + rho_j - r_ij > 0 in a
packing whose force residual ``max_i |F_i| / <f>`` is below 1e-10
(:func:`pipeline.jamming.make_packing`), rattlers (fewer than d + 1 contacts: 3 for disks,
4 for spheres, removed iteratively) excluded (the counts of :mod:`pipeline.dimension`; the
dimension is the packing record's own, :func:`pipeline.dimension.dimension_of`).
:func:`contact_threshold_sensitivity` recounts the contacts of the same packings with the stricter rules

* overlap ``delta > t <delta>`` for ``t`` in :data:`OVERLAP_THRESHOLDS`, and
* force ``f > f_min <f>`` for ``f_min`` in :data:`FORCE_THRESHOLDS`
  (for the harmonic contact ``f = k delta``: the same rule in other units,
  listed because other codes state it in forces; for the law
  ``f = k delta^(alpha - 1)`` of a packing with another contact exponent,
  :func:`pipeline.packing.contact_exponent_of`, a threshold on delta^(alpha - 1)),

the rattlers removed again for each rule, and records the distribution of
the smallest overlaps and of the smallest gaps ``g = r_ij - rho_i - rho_j > 0``
(both in units of ``<delta>``): :func:`weak_contact_distribution`.

The packings are one per pressure (and size), the packing index 0 of the
study's ensemble: :func:`sample_packings` copies them from the study's
packing task files when those exist, and otherwise makes them again with
:func:`pipeline.jamming.make_packing` from the study's own seeds
(:func:`pipeline.tasks.plan_tasks`); each is checked against the Delta z and
phi that the merged dataset stores for the same packing, and the report says
whether it matched.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.spatial import cKDTree

from pipeline.analysis.stats import Estimate
from pipeline.dimension import DIM, dimension, dimension_of
from pipeline.errors import AnalysisError
from pipeline.packing import CONTACT_EXPONENT, contact_exponent_of, contact_state, remove_rattlers, validate_geometry

logger = logging.getLogger(__name__)

__all__ = [
    "OVERLAP_THRESHOLDS", "FORCE_THRESHOLDS", "SAMPLE_DIR", "ContactThresholds", "contact_threshold_sensitivity",
    "weak_contact_distribution", "delta_z_at_threshold", "datasets_rule", "sample_packings", "sample_path",
]

#: Overlap thresholds t / <delta> of issue 23 (0: the datasets' own rule, overlap > 0).
OVERLAP_THRESHOLDS = (0.0, 1e-4, 1e-3, 1e-2)
#: Force thresholds f / <f> (harmonic contacts: f = k delta).
FORCE_THRESHOLDS = (1e-4, 1e-3)
#: Where a study's sample packings live (under its results directory).
SAMPLE_DIR = "packings_sample"


def datasets_rule(dim: int = DIM) -> str:
    """The datasets' contact rule in words, with the rattler threshold d + 1 of dimension ``dim``.

    Examples
    --------
    >>> datasets_rule(3).endswith("rattlers (< 4 contacts) removed iteratively")
    True
    """
    return ("overlap > 0 in a packing relaxed to force residual max|F_i|/<f> < 1e-10 (or the round-off floor "
            f"8 eps L/<f> where that is larger), rattlers (< {dimension(dim).rattler_threshold} contacts) "
            "removed iteratively")


def delta_z_at_threshold(i, j, strength, n, threshold, dim: int = DIM):
    """Delta z = z - z_c (z - 4 for disks, z - 6 for spheres) of the contacts whose ``strength`` exceeds ``threshold``.

    The rattlers (fewer than d + 1 contacts) are removed again under the rule.

    Parameters
    ----------
    i, j : int arrays
        The overlapping pairs (all of them, rattlers included).
    strength : float array
        Overlap or force of each pair.
    n : int
        Number of particles N.
    threshold : float
        Contacts with ``strength > threshold`` count.
    dim : int, optional
        The dimension d of the packing (2, disks, by default; 3, spheres):
        its rattler threshold d + 1 and z_c = 2 d (:mod:`pipeline.dimension`).

    Returns
    -------
    (delta_z, n_nonrattlers)

    Examples
    --------
    >>> # a ring of 4 particles, each with 2 contacts: every particle is a rattler
    >>> delta_z_at_threshold(np.array([0, 1, 2, 0]), np.array([1, 2, 3, 3]), np.ones(4), 4, 0.0)
    (nan, 0)
    """
    keep = strength > threshold
    pairs = np.stack([i[keep], j[keep]], axis=1)
    rattler = remove_rattlers(pairs, n, dim=dim)
    backbone = ~(rattler[pairs[:, 0]] | rattler[pairs[:, 1]]) if pairs.size else np.zeros(0, bool)
    n_prime = int(n - np.count_nonzero(rattler))
    if n_prime == 0:
        return float("nan"), 0
    d = dimension(dim)
    return d.delta_z(d.coordination(np.count_nonzero(backbone), n_prime)), n_prime


def _gaps(position, radius, box, factor=1.2):
    """Gaps g = r_ij - rho_i - rho_j > 0 of the non-touching pairs with r_ij < factor (rho_i + rho_j)."""
    tree = cKDTree(np.mod(position, box), boxsize=box)
    pairs = tree.query_pairs(factor * 2.0 * float(radius.max()), output_type="ndarray")
    d = position[pairs[:, 1]] - position[pairs[:, 0]]
    d -= box * np.round(d / box)
    r = np.sqrt(np.sum(d * d, axis=1))
    g = r - radius[pairs[:, 0]] - radius[pairs[:, 1]]
    near = r < factor * (radius[pairs[:, 0]] + radius[pairs[:, 1]])
    return np.sort(g[near & (g > 0)])


def weak_contact_distribution(packing, *, n_smallest=None):
    """The smallest overlaps and gaps of one packing, in units of the mean backbone overlap <delta>.

    Returns ``(overlaps, gaps, mean_overlap)``: every backbone overlap delta / <delta>
    and every gap g / <delta> of a near pair (r < 1.2 (rho_i + rho_j)), both ascending
    (the first ``n_smallest`` of each when given). Disks or spheres: the packing's own dimension.
    """
    position, radius, box = validate_geometry(packing.position, packing.radius, packing.box_length,
                                              dim=dimension_of(packing).d)
    st = contact_state(position, radius, box, contact_exponent_of(packing))
    mean = _mean_overlap(st)
    if not mean > 0:
        raise AnalysisError("weak_contact_distribution: the packing has no backbone")
    ov = np.sort(st.overlap[st.backbone]) / mean
    gaps = _gaps(position, radius, box) / mean
    if n_smallest is not None:
        ov, gaps = ov[:n_smallest], gaps[:n_smallest]
    return ov, gaps, mean


def _mean_overlap(st) -> float:
    """<delta> over the backbone contacts of a ContactState (0 without a backbone).

    At alpha = 2 the state's mean force <f> itself (f = delta: the same
    number, as before the contact law had an exponent).
    """
    if st.contact_exponent == CONTACT_EXPONENT or not st.mean_force > 0:
        return float(st.mean_force)
    return float(np.mean(st.overlap[st.backbone]))


@dataclass(frozen=True)
class ContactThresholds:
    """Delta z of the sample packings under every contact rule (:func:`contact_threshold_sensitivity`).

    ``table`` is a Dataset over (rule, pressure) [and ``n_particles``] with
    ``delta_z`` (mean over the packings at that pressure; one packing per
    pressure here) and ``relative_change`` = Delta z(rule) / Delta z(overlap > 0) - 1;
    ``rules`` the rule labels ("overlap > 0", "overlap > 1e-4 <delta>", ...);
    ``overlaps`` and ``gaps`` the per-pressure smallest overlaps and gaps in
    units of <delta> (for the histogram P(delta / <delta>)); ``matched`` per
    pressure whether the packing reproduces the dataset's Delta z and phi
    (None when the dataset was not given); ``largest_change`` the largest
    ``|relative_change|`` over every rule and pressure, with the rule and pressure;
    ``rule`` the datasets' rule in words (:func:`datasets_rule`; the class
    attribute is that of disks), ``dim`` the packings' dimension and
    ``contact_exponent`` their contact law's alpha.
    """

    table: xr.Dataset
    rules: tuple
    overlaps: dict
    gaps: dict
    matched: dict
    largest_change: Estimate
    largest_change_at: tuple
    max_residual: float = float("nan")
    rule: str = datasets_rule(DIM)
    dim: int = DIM
    contact_exponent: float = CONTACT_EXPONENT

    def as_summary(self) -> dict:
        """The ``contact_threshold_sensitivity`` entry of ``summary.json``: rule -> {pressure: mean Delta z}."""
        tab = {}
        for r, rule in enumerate(self.rules):
            tab[rule] = {f"{p:g}": _none(self.table["delta_z"].values[r, a])
                         for a, p in enumerate(self.table["pressure"].values)}
        return {"value": _none(self.largest_change.value), "error": None, "error_statistical": None,
                "error_systematic": None, "rule": self.rule, "max_force_residual": _none(self.max_residual),
                "what": "value: the largest |Delta z(rule) / Delta z(overlap > 0) - 1| over the rules and pressures",
                "largest_at": {"rule": self.largest_change_at[0], "pressure": self.largest_change_at[1]},
                "table": tab,
                "matches_dataset": {f"{p:g}": m for p, m in self.matched.items()}}


def _none(x):
    return float(x) if np.isfinite(x) else None


def _rules(overlap_thresholds, force_thresholds):
    out = [("overlap", t, "overlap > 0" if t == 0 else f"overlap > {t:g} <delta>") for t in overlap_thresholds]
    out += [("force", f, f"force > {f:g} <f>") for f in force_thresholds]
    return out


def contact_threshold_sensitivity(packings, *, dataset=None, overlap_thresholds=OVERLAP_THRESHOLDS,
                                  force_thresholds=FORCE_THRESHOLDS, n_smallest=200, atol=1e-12):
    """Delta z of packings under stricter contact rules (module docstring), per pressure.

    Parameters
    ----------
    packings : dict
        ``{pressure: [Packing, ...]}``.
    dataset : Dataset, optional
        The merged dataset (``gstar.nc``) with the coords ``delta_z`` and ``phi``
        over (pressure, packing); each packing's own Delta z (overlap > 0) and
        phi are compared with packing index 0 of its pressure (within ``atol``).
    n_smallest : int
        How many of the smallest overlaps and gaps per pressure to keep.

    Returns
    -------
    ContactThresholds
    """
    if not packings:
        raise AnalysisError("contact_threshold_sensitivity: no packings")
    # one dimension and one contact law for all: the rules, z_c and the rattler threshold depend on them
    dims = {dimension_of(pk).d for pks in packings.values() for pk in pks}
    alphas = {contact_exponent_of(pk) for pks in packings.values() for pk in pks}
    if len(dims) != 1 or len(alphas) != 1:
        raise AnalysisError(f"contact_threshold_sensitivity: the packings mix dimensions {sorted(dims)} or contact "
                            f"exponents {sorted(alphas)}: analyse each on its own")
    (dim,), (alpha,) = dims, alphas
    rules = _rules(overlap_thresholds, force_thresholds)
    pressures = sorted(packings, reverse=True)
    dz = np.full((len(rules), len(pressures)), np.nan)
    overlaps, gaps, matched = {}, {}, {}
    residuals = []
    for a, p in enumerate(pressures):
        per_rule = [[] for _ in rules]
        ov_all, gap_all = [], []
        for packing in packings[p]:
            position, radius, box = validate_geometry(packing.position, packing.radius, packing.box_length, dim=dim)
            st = contact_state(position, radius, box, alpha)
            residuals.append(float(st.residual))
            n = radius.shape[0]
            mean = _mean_overlap(st)      # <delta> over the backbone of the datasets' rule
            for r, (kind, t, _) in enumerate(rules):
                # harmonic contacts: f = k delta, k = 1 (st.force is st.overlap), so the force rule compares
                # the same numbers; otherwise f = delta^(alpha - 1) against t <f>
                if kind == "force":
                    per_rule[r].append(delta_z_at_threshold(st.i, st.j, st.force, n, t * st.mean_force, dim)[0])
                else:
                    per_rule[r].append(delta_z_at_threshold(st.i, st.j, st.overlap, n, t * mean, dim)[0])
            ov, g, _ = weak_contact_distribution(packing, n_smallest=n_smallest)
            ov_all.append(ov)
            gap_all.append(g)
        dz[:, a] = [np.nanmean(v) for v in per_rule]
        overlaps[float(p)] = np.sort(np.concatenate(ov_all))[:n_smallest]
        gaps[float(p)] = np.sort(np.concatenate(gap_all))[:n_smallest]
        if dataset is not None:
            first = packings[p][0]
            ref = dataset.sel(pressure=p, method="nearest").isel(packing=0)
            phi = dimension_of(first).packing_fraction(np.asarray(first.radius), first.box_length)
            matched[float(p)] = bool(abs(per_rule[0][0] - float(ref["delta_z"])) <= atol
                                     and abs(phi - float(ref["phi"])) <= atol)
    with np.errstate(invalid="ignore", divide="ignore"):
        # relative to the datasets' rule; undefined (NaN) where that Delta z is 0 (an isostatic packing)
        rel = np.where(dz[0:1] > 0, dz / np.where(dz[0:1] > 0, dz[0:1], 1.0) - 1.0, np.nan)
    k = np.nanargmax(np.abs(rel)) if np.isfinite(rel).any() else 0
    r_k, a_k = np.unravel_index(k, rel.shape)
    labels = tuple(lab for _, _, lab in rules)
    table = xr.Dataset({"delta_z": (("rule", "pressure"), dz), "relative_change": (("rule", "pressure"), rel)},
                       coords={"rule": list(labels), "pressure": np.asarray(pressures, float)})
    table["delta_z"].attrs = {"units": "1",
                              "long_name": f"Delta z = z - {dimension(dim).z_c} under the contact rule"}
    largest = float(np.abs(rel[r_k, a_k])) if np.isfinite(rel[r_k, a_k]) else float("nan")
    return ContactThresholds(table, labels, overlaps, gaps, matched, Estimate(largest, float("nan")),
                             (labels[r_k], float(pressures[a_k])), max(residuals), datasets_rule(dim), dim, alpha)


# --------------------------------------------------------------------------- the sample packings

def sample_path(root, n, pressure) -> Path:
    """The sample packing of size ``n`` at ``pressure`` under a study's results directory ``root``."""
    return Path(root) / SAMPLE_DIR / f"N{n}_p{pressure:.2e}_k0.nc"


def sample_packings(config, results_root="results", *, make=True):
    """One packing per pressure and size (index 0), in ``results/<study>/packings_sample/``.

    For every size of ``config`` (:func:`pipeline.config.study_sizes`) and
    pressure: the study's packing task file of index 0 when it exists (copied
    over a sample that differs from it: a regenerated study refreshes its
    samples); else the sample file if the task of the plan made it (its recorded
    ``task_key``: a sample of an earlier plan, another protocol say, is stale and
    never used); else (``make=True``) the packing made again by
    :func:`pipeline.jamming.make_packing` with the task's own parameters and
    seed (deterministic from the seed). Returns ``{n: {pressure: Packing}}``
    (sizes or pressures without a packing are left out).
    """
    from pipeline.config import size_config, study_sizes
    from pipeline.jamming import make_packing
    from pipeline.packing_io import read_packing, write_packing
    from pipeline.tasks import plan_tasks, study_dir, task_file_is_valid

    root = study_dir(config, results_root)
    out = {}
    for n in study_sizes(config):
        sub = size_config(config, n)
        sub_root = study_dir(sub, results_root)
        for task in plan_tasks(sub):
            if task.kind != "packing" or task.labels["packing"] != 0:
                continue
            p = task.labels["pressure"]
            path = sample_path(root, n, p)
            source = sub_root / task.relpath
            if source.exists():   # the study's own packing: it replaces a sample that differs from it
                packing = read_packing(source)
                if not (path.exists() and _same_geometry(read_packing(path), packing)):
                    logger.info("sample packing N=%d p=%g copied from %s", n, p, source)
                    path.parent.mkdir(parents=True, exist_ok=True)
                    write_packing(packing, path)
            elif not task_file_is_valid(path, task.key):  # absent, or made by another plan (protocol)
                if make:
                    params = dict(task.params)
                    n_, pressure = params.pop("n"), params.pop("pressure")
                    logger.info("sample packing N=%d p=%g: making it (seed %s)", n, p, params.get("seed"))
                    packing = make_packing(n_, pressure, **params)
                    packing.meta.update(task_key=task.key)
                    path.parent.mkdir(parents=True, exist_ok=True)
                    write_packing(packing, path)
                else:
                    continue
            out.setdefault(n, {})[float(p)] = read_packing(path)
    return out


def _same_geometry(a, b):
    return (a.box_length == b.box_length and np.array_equal(a.radius, b.radius)
            and np.array_equal(a.position, b.position))
