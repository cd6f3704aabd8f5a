r"""Every G*, eigenrate and D(s) method on sphere packings (d = 3, issue 26), against exact references.

Jammed sphere packings of N = 64 (``make_packing(64, 1e-3, seed=..., dim=3)``),
harmonic and Hertzian (alpha = 5/2), at beta = 1 and at beta = 0.1 with the
pre-stress term. References, none of them the method under test:

* G*: ``direct`` (sparse LU) for ``krylov``, ``amg``, ``spectral`` and ``auto``;
  none may fall back to ``direct``.
* The limits (eqn:J, fig. circuit): with all the dense modes,
  ``J*(omega) = sum_n a_n / (s_n + i omega)``, ``a_n = 1 / (Omega eta_n)``, so
  ``G0 = 1 / J0`` and ``eta0 = J1 / J0^2`` with ``J0 = sum a_n / s_n``,
  ``J1 = sum a_n / s_n^2`` (omega -> 0), and ``eta_inf = 1 / A``,
  ``G_inf = sum a_n s_n / A^2`` with ``A = sum a_n`` (omega -> infinity).
  Against :func:`pipeline.response.quasistatic_limits` and
  :func:`~pipeline.response.high_frequency_limits` (sparse solves).
* The FCC crystal (G0 and eta0 by hand, ``tests/test_matrices3d.py``):
  ``G* = G0 + i omega eta0`` exactly with every method, at the lattice origin
  (an exactly zero strain column) and shifted (a round-off one).
* beta = 0 without pre-stress (eqn:beta0), harmonic contacts: ``B = tau0 K``, so
  ``G* = G0 (1 + i omega tau0)`` exactly, every rate is ``1 / tau0`` and
  ``eta0 = G_inf = eta_inf = G0`` (tau0 = 1), with every method. (Hertzian
  contacts: the damping stays linear, ``B != tau0 K``; there ``direct`` is the reference.)
* eta_inf as beta -> infinity: a jammed sphere packing has more sliding
  constraints (2M) than unknowns (6N' - 3), so no field without sliding
  exists, :func:`~pipeline.response.no_sliding_viscosity` says NaN, and
  ``eta_inf(beta) / beta -> c``, ``c Omega = min_y |S y + s|^2`` (least squares).
* Eigenrates: ``dense`` for ``block-krylov``, ``shift-invert`` and ``lobpcg``.
* eta_n and Gamma_n (eqn:Gamma) by hand from the full-layout modes: the
  damping form of the full B and ``|Delta u - (n . Delta u) n|^2``, the
  tangential relative displacement with its two components.
* D(s): the dense spectrum's histogram, bin by bin, for ``slicing`` and
  ``dense`` counts; ``slq`` within its errors. The inertia shift of slicing
  (3 rotations per sphere) against the dense inertia of ``K_b - sigma B_b``.
* Inputs: ``[ensemble] dim`` and ``jamrheo pack --dim`` refuse anything but
  2 or 3 in one line, and a list of dimensions; ``jamrheo info`` names the
  dimension.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from pipeline.config import parse_config
from pipeline.dos import dos_counts, dos_edges
from pipeline.errors import ConfigError, JamrheoWarning
from pipeline.jamming import make_packing
from pipeline.matrices import damping_matrix, linear_system, relative_displacement_operators
from pipeline.modes import relaxational_modes
from pipeline.packing import ContactGeometry, contact_force
from pipeline.response import (
    complex_shear_modulus,
    high_frequency_limits,
    no_sliding_viscosity,
    quasistatic_limits,
)

#: The contact laws: (seed, alpha).
LAWS = {"harmonic": (1, 2.0), "hertz": (2, 2.5)}
#: (law, beta, prestress) of the systems every method is checked on.
CASES = [("harmonic", 1.0, False), ("hertz", 1.0, False), ("harmonic", 0.1, True), ("hertz", 0.1, True)]
OMEGA = np.geomspace(1e-4, 1e2, 7)
E3 = np.diag([0.5, -0.5, 0.0])


@pytest.fixture(scope="module")
def packings():
    # "ladder": the packings these checks were written on (the eta_inf slope's O(1/beta) term is packing-dependent)
    return {law: make_packing(64, 1e-3, seed=seed, dim=3, contact_exponent=alpha, protocol="ladder")
            for law, (seed, alpha) in LAWS.items()}


@pytest.fixture(scope="module", params=CASES, ids=[f"{c[0]}-beta{c[1]:g}{'-prestress' * c[2]}" for c in CASES])
def system(request, packings):
    law, beta, prestress = request.param
    return linear_system(packings[law], beta=beta, prestress=prestress)


@pytest.fixture(scope="module")
def dense(system):
    return relaxational_modes(system, method="dense")


@pytest.fixture(scope="module")
def direct(system):
    return complex_shear_modulus(system, OMEGA, method="direct")


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b)) / np.abs(np.asarray(b))))


def test_the_systems_are_spheres_with_three_rotations_each(system, dense):
    n = system.n_particles
    assert system.dim.d == 3 and system.n_rotation == 3 * n and system.n_condensed == 3 * n - 2
    assert len(dense) == dense.n_modes_total == 3 * n - 2
    assert np.max(dense.residual) < 1e-10


# ----------------------------------------------------------------------------------------------- G*
@pytest.mark.parametrize("method", ["krylov", "amg", "spectral", "auto"])
def test_gstar_methods_agree_with_direct(system, direct, method):
    res = complex_shear_modulus(system, OMEGA, method=method)
    assert not res.fallback.any(), res.info
    assert "direct" not in set(res.method)
    assert _rel(res.modulus, direct.modulus) < 1e-8


def test_limits_are_the_modal_sums(system, dense):
    """G0, eta0, G_inf, eta_inf (sparse solves) against the Kelvin-Voigt series of all dense modes (eqn:J)."""
    s = dense.eigenrate
    assert np.all(s > 0)
    a = 1.0 / (system.volume * dense.mode_viscosity)
    j0, j1, total = np.sum(a / s), np.sum(a / s**2), np.sum(a)
    g0, eta0 = quasistatic_limits(system)
    g_inf, eta_inf = high_frequency_limits(system)
    assert g0 == pytest.approx(1.0 / j0, rel=1e-9)
    assert eta0 == pytest.approx(j1 / j0**2, rel=1e-8)
    assert eta_inf == pytest.approx(1.0 / total, rel=1e-9)
    assert g_inf == pytest.approx(np.sum(a * s) / total**2, rel=1e-8)
    assert 0 < g0 < g_inf and 0 < eta_inf < eta0


def test_beta0_is_kelvin_voigt_with_every_method(packings):
    """eqn:beta0: at beta = 0 without pre-stress G* = G0 (1 + i omega tau0), all rates 1/tau0 (tau0 = 1)."""
    system = linear_system(packings["harmonic"], beta=0.0)
    assert system.n_rotation == 0
    g0, eta0 = quasistatic_limits(system)
    g_inf, eta_inf = high_frequency_limits(system)
    assert eta0 == pytest.approx(g0, rel=1e-10) and g_inf == pytest.approx(g0, rel=1e-10)
    assert eta_inf == pytest.approx(g0, rel=1e-10)
    exact = g0 * (1.0 + 1j * OMEGA)
    for method in ("direct", "krylov", "amg", "spectral", "auto"):
        res = complex_shear_modulus(system, OMEGA, method=method)
        assert not res.fallback.any(), (method, res.info)
        assert _rel(res.modulus, exact) < 1e-9, method
    rates = relaxational_modes(system, method="dense").eigenrate
    assert np.max(np.abs(rates - 1.0)) < 1e-10


def test_beta0_hertzian_methods_agree_with_direct(packings):
    """Hertzian contacts at beta = 0: eqn:beta0 does not hold, every method agrees with direct.

    B = b_par sum n n^T but K has k_ij = (alpha - 1) k delta^(alpha - 2), so B != tau0 K and eta0 != G0 tau0.
    """
    system = linear_system(packings["hertz"], beta=0.0)
    g0, eta0 = quasistatic_limits(system)
    assert abs(eta0 / g0 - 1.0) > 0.1
    ref = complex_shear_modulus(system, OMEGA, method="direct").modulus
    assert ref[0].real == pytest.approx(g0, rel=1e-3)
    for method in ("krylov", "amg", "spectral", "auto"):
        res = complex_shear_modulus(system, OMEGA, method=method)
        assert not res.fallback.any(), (method, res.info)
        assert _rel(res.modulus, ref) < 1e-8, method


def test_eta_inf_grows_like_beta_without_a_field_that_does_not_slide(packings, caplog):
    """2M > 6N' - 3: no field without sliding; eta_inf(beta) / beta -> min_y |S y + s|^2 / Omega."""
    packing = packings["harmonic"]
    limit = no_sliding_viscosity(packing)
    assert "no field without sliding" in caplog.text
    assert np.isnan(limit.viscosity) and limit.n_contacts > limit.n_unknowns
    system = linear_system(packing, beta=1.0)
    _, _, slide = relative_displacement_operators(system)
    slide = slide.toarray()
    y = np.linalg.lstsq(slide[:, :-1], -slide[:, -1], rcond=None)[0]
    c = float(np.sum((slide[:, :-1] @ y + slide[:, -1]) ** 2)) / system.volume
    assert c > 0
    eta = [high_frequency_limits(linear_system(packing, beta=b))[1] for b in (1.0, 1e2, 1e4, 1e6)]
    assert np.all(np.diff(eta) > 0)
    # eta_inf(beta) = c beta + O(1): the slope between the two largest betas is c to O(1/beta^2)
    assert (eta[-1] - eta[-2]) / (1e6 - 1e4) == pytest.approx(c, rel=1e-6)


# ------------------------------------------------------------------------------------ the FCC crystal
FCC_CELLS, FCC_A, FCC_RHO = 2, 1.0, 0.36


def fcc_geometry(alpha, origin):
    """The FCC crystal of ``tests/test_matrices3d.py`` in 2^3 cells (32 spheres, 192 contacts), shifted."""
    basis = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    cells = np.array([(x, y, z) for x in range(FCC_CELLS) for y in range(FCC_CELLS) for z in range(FCC_CELLS)])
    pos = FCC_A * (cells[:, None, :] + basis[None, :, :]).reshape(-1, 3) + np.asarray(origin)
    box = FCC_CELLS * FCC_A
    i, j = np.triu_indices(pos.shape[0], 1)
    rij = pos[j] - pos[i]
    rij -= box * np.round(rij / box)
    dist = np.linalg.norm(rij, axis=1)
    keep = dist < 2 * FCC_RHO
    i, j, rij, dist = i[keep], j[keep], rij[keep], dist[keep]
    overlap = 2 * FCC_RHO - dist
    return ContactGeometry(particle=np.arange(pos.shape[0]), radius=np.full(pos.shape[0], FCC_RHO),
                           i=i.astype(np.int64), j=j.astype(np.int64), rij=rij, distance=dist, overlap=overlap,
                           force=np.asarray(contact_force(overlap, alpha), dtype=float).copy(),
                           box_length=float(box), contact_exponent=float(alpha))


@pytest.mark.parametrize("origin", [(0.0, 0.0, 0.0), (0.7, 1.3, 0.9)], ids=["exact", "shifted"])
@pytest.mark.parametrize("alpha, beta, prestress", [(2.0, 1.0, False), (2.5, 0.3, True), (2.0, 0.0, False)])
def test_fcc_crystal_g_star_with_every_method(origin, alpha, beta, prestress):
    """G* = G0 + i omega eta0 of the FCC crystal (derived in tests/test_matrices3d.py) by every method.

    ``G0 = k_c / (2 a) - 3 f / (sqrt 2 a^2)`` (the second term with pre-stress), ``eta0 = (1 + 3 beta) / (2 a)``.
    At the lattice origin the strain column of the system is exactly zero (the affine shortcut of the
    sparse methods); shifted, it is round-off (~1e-16) and every method solves.
    """
    system = linear_system(fcc_geometry(alpha, origin), beta=beta, prestress=prestress)
    assert system.n_particles == 32 and system.geometry.i.size == 192
    assert (not np.any(system.stiffness_strain)) == (origin[0] == 0.0)
    delta = 2 * FCC_RHO - FCC_A / np.sqrt(2)
    g0 = (alpha - 1) * delta ** (alpha - 2) / (2 * FCC_A)
    if prestress:
        g0 -= 3 * delta ** (alpha - 1) / (np.sqrt(2) * FCC_A**2)
    eta0 = (1 + 3 * beta) / (2 * FCC_A)
    exact = g0 + 1j * OMEGA * eta0
    for method in ("direct", "krylov", "amg", "spectral", "auto"):
        res = complex_shear_modulus(system, OMEGA, method=method, on_failure="raise")
        assert _rel(res.modulus, exact) < 1e-12, method
        assert np.all(res.residual < 1e-6), method
    assert quasistatic_limits(system) == pytest.approx((g0, eta0), rel=1e-12)
    assert high_frequency_limits(system) == pytest.approx((g0, eta0), rel=1e-12)


# ------------------------------------------------------------------------------------------- modes
@pytest.mark.parametrize("method, k", [("block-krylov", 16), ("shift-invert", 16), ("lobpcg", 10)])
def test_eigensolvers_agree_with_dense(system, dense, method, k):
    modes = relaxational_modes(system, k=k, method=method)
    assert len(modes) == k and modes.n_modes_total == dense.n_modes_total
    assert _rel(modes.eigenrate, dense.eigenrate[:k]) < 1e-8
    assert np.max(modes.residual) < 1e-6
    # eta_n and Gamma_n of the modes whose rate is not (nearly) degenerate: their vectors are unique
    s = dense.eigenrate
    gap = np.minimum(np.diff(s, prepend=-np.inf)[:k], np.diff(s)[:k]) / s[:k]
    single = gap > 1e-4
    assert single.sum() >= k // 2
    assert _rel(modes.mode_viscosity[single], dense.mode_viscosity[:k][single]) < 1e-6
    assert _rel(modes.nonaffinity[single], dense.nonaffinity[:k][single]) < 1e-6


def test_eta_n_and_gamma_n_by_hand(system, dense, packings):
    """eta_n = <s_n|B|s_n> / <s_n|sigma_hat>^2 with the full B; Gamma_n^2 with both tangential components."""
    g = system.geometry
    n = system.n_particles
    full = system.to_full(dense.bordered_vectors(system))  # (6N' + 1, m): u, theta, gamma
    b_full = damping_matrix(g, beta=system.beta)
    vbv = np.einsum("im,im->m", full, np.asarray(b_full @ full))
    assert np.allclose(vbv, 1.0, rtol=1e-9)  # S-normalised modes: <s_n|B|s_n> = 1
    eta = vbv / (system.volume * full[-1]) ** 2
    assert _rel(eta, dense.mode_viscosity) < 1e-9
    u = full[: 3 * n].reshape(n, 3, -1)
    gamma = full[-1]
    rij = np.asarray(g.rij)
    nrm = rij / np.asarray(g.distance)[:, None]
    du = u[g.j] - u[g.i] + (rij @ E3)[:, :, None] * gamma[None, None, :]
    par = np.einsum("ca,cam->cm", nrm, du)
    perp2 = np.sum(du**2, axis=1) - par**2  # |(1 - n n^T) Delta u|^2
    gamma_n = np.sqrt(np.mean(perp2, axis=0) / np.mean(par**2, axis=0))
    assert _rel(dense.nonaffinity, gamma_n) < 1e-9


# --------------------------------------------------------------------------------------------- D(s)
def _edges(rates, n_bins=14):
    """Log-spaced edges over the spectrum, none within 1e-6 (relative) of a rate (no count on an edge)."""
    for stretch in np.linspace(1.3, 2.0, 8):
        edges = dos_edges(rates[0] / stretch, rates[-1] * stretch, n_bins)
        if np.min(np.abs(rates[None, :] / edges[:, None] - 1.0)) > 1e-6:
            return edges
    raise AssertionError("no edges away from the rates")


def test_slicing_and_dense_counts_are_the_dense_histogram(system, dense):
    edges = _edges(dense.eigenrate)
    exact = np.histogram(dense.eigenrate, edges)[0]
    for method in ("slicing", "dense"):
        counts = dos_counts(system, edges, method=method)
        assert counts.n_modes == 3 * system.n_particles - 2
        assert np.array_equal(counts.count, exact), method
        assert counts.info["n_below"] == 0 and counts.info["n_above"] == 0


def test_slicing_shift_is_three_rotations_per_sphere(system, dense):
    """neg(K_b - sigma B_b) = 3 N' + #{s_n < sigma} (Haynsworth), from the dense bordered pencil."""
    kb = system.bordered_stiffness().toarray()
    bb = system.bordered_damping().toarray()
    s = dense.eigenrate
    for sigma in np.sqrt(s[[3, 40, 120]] * s[[4, 41, 121]]):  # between two rates
        neg = int(np.sum(scipy.linalg.eigvalsh(kb - sigma * bb) < 0))
        assert neg == 3 * system.n_particles + int(np.sum(s < sigma))
    with pytest.warns(JamrheoWarning, match="41 below"):
        one = dos_counts(system, np.array([s[40] * 0.5 + s[41] * 0.5, s[-1] * 2]), method="slicing")
    assert one.info["n_below"] == 41 and one.count[0] == s.size - 41


def test_slq_counts_within_their_errors(packings):
    system = linear_system(packings["hertz"], beta=1.0)
    rates = relaxational_modes(system, method="dense").eigenrate
    edges = _edges(rates, 8)
    exact = np.histogram(rates, edges)[0]
    est = dos_counts(system, edges, method="slq", seed=3, options={"n_probe": 40, "lanczos_steps": 60})
    ok = np.isfinite(est.count)
    assert ok.sum() >= 4
    assert np.all(np.abs(est.count[ok] - exact[ok]) <= 4 * est.count_error[ok] + 0.5)


# -------------------------------------------------------------------------------------------- inputs
CONFIG = '[study]\nname = "t"\n[ensemble]\npressures = [1e-3]\n'


def test_config_dim_defaults_to_two_and_takes_three():
    assert parse_config(CONFIG).ensemble.dim == 2
    assert parse_config(CONFIG + "dim = 3\n").ensemble.dim == 3
    assert parse_config(CONFIG + "dim = 2\n").ensemble == parse_config(CONFIG).ensemble


@pytest.mark.parametrize("value, phrase", [
    ("4", "must be 2 or 3 (2: disks, 3: spheres), got 4"),
    ("1", "must be 2 or 3"), ("3.0", "must be 2 or 3"), ('"3"', "must be 2 or 3"), ("true", "must be 2 or 3"),
    ("[2, 3]", "one dimension per config"),
])
def test_config_refuses_other_dimensions_in_one_line(value, phrase):
    with pytest.raises(ConfigError) as err:
        parse_config(CONFIG + f"dim = {value}\n")
    message = str(err.value)
    assert "\n" not in message and "key 'ensemble.dim'" in message and phrase in message, message


def test_cli_pack_dim_3_and_info(tmp_path, capsys):
    from pipeline.cli import DIMENSIONS, main
    from pipeline.dimension import SUPPORTED_DIMENSIONS
    from pipeline.packing import check_force_balance
    from pipeline.packing_io import read_packing

    assert DIMENSIONS == SUPPORTED_DIMENSIONS
    out = tmp_path / "s.nc"
    assert main(["pack", "--n", "64", "--pressure", "1e-3", "--seed", "4", "--dim", "3", "--out", str(out)]) == 0
    packing = read_packing(out)
    assert packing.position.shape == (64, 3)
    check_force_balance(packing)
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    lines = dict(line.split(None, 1) for line in capsys.readouterr().out.splitlines()[1:])
    assert lines["dim"].strip() == "3 (spheres)" and lines["N"].strip() == "64"
    assert float(lines["z_iso"]) == pytest.approx(6 - 4 / (64 - int(lines["rattlers"])))


@pytest.mark.parametrize("value", ["4", "1", "3.0", "x"])
def test_cli_pack_refuses_other_dimensions_in_one_line(tmp_path, capsys, value):
    from pipeline.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["pack", "--n", "64", "--pressure", "1e-3", "--dim", value, "--out", str(tmp_path / "x.nc")])
    assert stop.value.code != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "argument --dim" in err[0] and "Traceback" not in err[0], err
    assert not (tmp_path / "x.nc").exists()
