"""Tests of pipeline.packing_io: packing files (netCDF and text), their schema and their errors."""

from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import pytest
import xarray as xr

from pipeline.errors import InputError, PackingFileError
from pipeline.packing import Packing, contact_geometry, describe_packing
from pipeline.packing_io import read_packing, write_packing


def _random_packing(n=20, seed=0, full=True) -> Packing:
    rng = np.random.default_rng(seed)
    box = 7.0 + rng.random()  # not a round number: exercises the %.17g text format
    packing = Packing(
        position=rng.random((n, 2)) * box,
        radius=0.5 + 0.2 * rng.random(n),
        box_length=box,
    )
    if full:
        packing.pressure = 1.234567890123e-3
        packing.phi = 0.8412345678901234
        packing.contacts = np.array([[0, 1], [1, 5], [3, n - 1]], dtype=np.int64)
        packing.rattler = rng.random(n) < 0.2
        packing.seed = 12345
        packing.n_iterations = 4321
        packing.residual = 3.3e-12
        packing.meta = {"distribution": "bidisperse", "radius_ratio": 1.4, "target_pressure": 1e-3,
                        "n_fire": 7, "sizes": np.array([0.5, 0.7])}
    return packing


def _assert_same_geometry(a: Packing, b: Packing):
    # exact: a round trip must not lose a single bit
    assert a.box_length == b.box_length
    assert a.position.dtype == np.float64 and a.radius.dtype == np.float64
    np.testing.assert_array_equal(a.position, b.position)
    np.testing.assert_array_equal(a.radius, b.radius)


# --------------------------------------------------------------------------- round trips
def test_netcdf_round_trip_is_exact_and_keeps_every_field(tmp_path):
    packing = _random_packing()
    write_packing(packing, tmp_path / "p.nc")
    back = read_packing(tmp_path / "p.nc")
    _assert_same_geometry(back, packing)
    for key in ("pressure", "phi", "seed", "n_iterations", "residual"):
        assert getattr(back, key) == getattr(packing, key), key
    np.testing.assert_array_equal(back.contacts, packing.contacts)
    assert back.contacts.dtype == np.int64
    np.testing.assert_array_equal(back.rattler, packing.rattler)
    assert back.rattler.dtype == bool
    assert back.meta.keys() == packing.meta.keys()
    for key, value in packing.meta.items():
        np.testing.assert_array_equal(back.meta[key], value)
    # netCDF -> Packing -> netCDF: the second file holds the same data
    write_packing(back, tmp_path / "q.nc")
    again = read_packing(tmp_path / "q.nc")
    _assert_same_geometry(again, packing)
    np.testing.assert_array_equal(again.rattler, packing.rattler)


def test_netcdf_schema_has_cf_attributes(tmp_path):
    write_packing(_random_packing(), tmp_path / "p.nc")
    with xr.open_dataset(tmp_path / "p.nc", engine="netcdf4") as ds:
        assert ds["position"].dims == ("particle", "xy")
        assert ds["position"].dtype == np.float64
        assert ds["radius"].dims == ("particle",)
        assert ds["contacts"].dims == ("contact", "pair")
        for name in ("position", "radius", "contacts", "rattler"):
            assert "units" in ds[name].attrs and "long_name" in ds[name].attrs, name
        assert isinstance(ds.attrs["box_length"], float | np.floating)
        assert "git_commit" in ds.attrs and "created" in ds.attrs


def test_text_round_trip_is_exact(tmp_path):
    packing = _random_packing(full=False)
    write_packing(packing, tmp_path / "p.txt")
    back = read_packing(tmp_path / "p.txt")
    _assert_same_geometry(back, packing)
    write_packing(back, tmp_path / "q.dat")
    assert (tmp_path / "q.dat").read_text() == (tmp_path / "p.txt").read_text()


def test_netcdf_to_text_to_netcdf_keeps_geometry(tmp_path):
    packing = _random_packing()
    write_packing(packing, tmp_path / "p.nc")
    write_packing(read_packing(tmp_path / "p.nc"), tmp_path / "p.txt")
    text = read_packing(tmp_path / "p.txt")
    assert text.contacts is None and text.rattler is None  # recomputed, not stored
    # the scalar fields travel in the header and read back exactly (issue 10: convert kept no metadata)
    for key in ("pressure", "phi", "residual", "seed", "n_iterations"):
        assert getattr(text, key) == getattr(packing, key) is not None
    write_packing(text, tmp_path / "back.nc")
    back = read_packing(tmp_path / "back.nc")
    _assert_same_geometry(back, packing)
    assert (back.pressure, back.phi, back.seed) == (packing.pressure, packing.phi, packing.seed)
    first = (tmp_path / "p.txt").read_text().splitlines()[0]
    assert first.startswith("# box_length ")


def test_text_header_fields_are_checked(tmp_path):
    body = "# box_length 3\n0 0 0.5\n1.5 1.5 0.5\n"
    (tmp_path / "a.txt").write_text("# pressure = 2e-3\n# seed: 7\n" + body)
    back = read_packing(tmp_path / "a.txt")
    assert (back.pressure, back.seed, back.phi) == (2e-3, 7, None)
    (tmp_path / "b.txt").write_text("# seed 1.5\n" + body)
    with pytest.raises(PackingFileError, match=r"b.txt, line 1: seed is not an integer: '1.5'"):
        read_packing(tmp_path / "b.txt")
    (tmp_path / "c.txt").write_text(body + "# phi 0.8\n# phi 0.9\n")
    with pytest.raises(PackingFileError, match="line 5: phi given twice"):
        read_packing(tmp_path / "c.txt")


def test_exchange_formats_by_content_and_suffix(tmp_path):
    packing = _random_packing()
    for suffix in (".xyz", ".extxyz", ".data", ".gsd"):
        write_packing(packing, tmp_path / f"p{suffix}")
        back = read_packing(tmp_path / f"p{suffix}")
        _assert_same_geometry(back, packing)
        assert (back.pressure, back.seed) == (packing.pressure, packing.seed)
    # a GSD file is recognised by its magic bytes whatever its name
    os.replace(tmp_path / "p.gsd", tmp_path / "gsd_named.dat")
    _assert_same_geometry(read_packing(tmp_path / "gsd_named.dat"), packing)
    # a text packing named .xyz or .data (first line '# box_length') is read as text
    write_packing(packing, tmp_path / "p.txt")
    for suffix in (".xyz", ".data"):
        os.replace(tmp_path / "p.txt", tmp_path / f"text{suffix}")
        _assert_same_geometry(read_packing(tmp_path / f"text{suffix}"), packing)
        os.replace(tmp_path / f"text{suffix}", tmp_path / "p.txt")
    # a broken file of an exchange format gets the exchange reader's one-line error
    (tmp_path / "bad.xyz").write_text("2\nno lattice here\nX 0 0 0 0.5\nX 1 1 0 0.5\n")
    with pytest.raises(PackingFileError, match="bad.xyz"):
        read_packing(tmp_path / "bad.xyz")
    (tmp_path / "bad.gsd").write_bytes(b"not a gsd file at all")
    with pytest.raises(PackingFileError, match="bad.gsd: corrupt or truncated GSD"):
        read_packing(tmp_path / "bad.gsd")


def test_empty_contact_list_and_huge_seed_round_trip(tmp_path):
    packing = _random_packing()
    packing.contacts = np.zeros((0, 2), dtype=np.int64)
    packing.seed = 2**100 + 7  # e.g. SeedSequence entropy: does not fit in int64
    write_packing(packing, tmp_path / "p.nc")
    back = read_packing(tmp_path / "p.nc")
    assert back.contacts.shape == (0, 2)
    assert back.seed == packing.seed


def test_format_detected_by_content_not_extension(tmp_path):
    packing = _random_packing()
    write_packing(packing, tmp_path / "p.nc")
    os.replace(tmp_path / "p.nc", tmp_path / "netcdf_named.dat")
    back = read_packing(tmp_path / "netcdf_named.dat")
    assert back.pressure == packing.pressure  # read as netCDF
    write_packing(packing, tmp_path / "p.txt")
    os.replace(tmp_path / "p.txt", tmp_path / "text_named.nc")
    _assert_same_geometry(read_packing(tmp_path / "text_named.nc"), packing)


def test_netcdf_classic_file_made_elsewhere_is_read(tmp_path):
    # a minimal file as another tool might write it: classic format, float32 radii, int rattler
    path = tmp_path / "classic.nc"
    position = np.array([[0.5, 0.5], [1.5, 0.5], [-0.25, 2.75]])
    ds = xr.Dataset(
        {"position": (("particle", "xy"), position),
         "radius": (("particle",), np.array([0.5, 0.5, 0.25], dtype=np.float32)),
         "rattler": (("particle",), np.array([0, 0, 1], dtype=np.int32))},
        attrs={"box_length": 2.5},
    )
    ds.to_netcdf(path, format="NETCDF3_CLASSIC")
    back = read_packing(path)
    assert back.n_particles == 3 and back.box_length == 2.5
    np.testing.assert_array_equal(back.position[2], [2.25, 0.25])  # wrapped into [0, L)
    np.testing.assert_array_equal(back.rattler, [False, False, True])
    assert back.pressure is None and back.contacts is None


def test_text_comments_blank_lines_and_wrapping(tmp_path):
    path = tmp_path / "elsewhere.xyz"
    path.write_text(
        "# made by hand\n"
        "# box_length = 4\n"
        "#   x   y   r\n"
        "\n"
        "0.5 0.5 0.5\n"
        "  -0.5   4.25\t0.5  \n"
        "8.5 -4.0 0.75\n"
        "# trailing comment\n"
    )
    packing = read_packing(path)
    np.testing.assert_array_equal(packing.position, [[0.5, 0.5], [3.5, 0.25], [0.5, 0.0]])
    np.testing.assert_array_equal(packing.radius, [0.5, 0.5, 0.75])
    assert packing.box_length == 4.0
    assert (packing.position >= 0).all() and (packing.position < packing.box_length).all()


def test_text_with_byte_order_mark_and_crlf(tmp_path):
    path = tmp_path / "windows.txt"
    path.write_bytes("\ufeff# box_length 3\r\n0.5 0.5 0.5\r\n1.5 0.5 0.5\r\n".encode("utf-8"))
    packing = read_packing(path)
    assert packing.box_length == 3.0 and packing.n_particles == 2


def test_wrapping_never_returns_the_box_length(tmp_path):
    path = tmp_path / "edge.txt"
    path.write_text("# box_length 3\n-1e-300 3.0 0.5\n1.0 1.0 0.5\n")
    packing = read_packing(path)
    assert (packing.position >= 0).all() and (packing.position < 3.0).all()


# --------------------------------------------------------------------------- malformed files
_GOOD = "0.5 0.5 0.5\n1.5 0.5 0.5\n"

TEXT_CASES = {
    "no_box": (_GOOD, "missing box length"),
    "box_not_number": ("# box_length ten\n" + _GOOD, "box_length is not a number"),
    "box_negative": ("# box_length -3\n" + _GOOD, "box_length must be positive"),
    "box_zero": ("# box_length 0\n" + _GOOD, "box_length must be positive"),
    "box_inf": ("# box_length inf\n" + _GOOD, "box_length must be positive and finite"),
    "box_nan": ("# box_length nan\n" + _GOOD, "box_length must be positive and finite"),
    "box_twice": ("# box_length 3\n# box_length 4\n" + _GOOD, "box_length given twice"),
    "nan_position": ("# box_length 3\n0.5 nan 0.5\n1.5 0.5 0.5\n", "non-finite value"),
    "inf_radius": ("# box_length 3\n0.5 0.5 inf\n1.5 0.5 0.5\n", "non-finite value"),
    "negative_radius": ("# box_length 3\n0.5 0.5 0.5\n1.5 0.5 -0.5\n", "negative or zero radius"),
    "zero_radius": ("# box_length 3\n0.5 0.5 0\n1.5 0.5 0.5\n", "negative or zero radius"),
    "two_columns": ("# box_length 3\n0.5 0.5\n1.5 0.5 0.5\n", "wrong column count"),
    "four_columns": ("# box_length 3\n0.5 0.5 0.5 1\n1.5 0.5 0.5\n", "wrong column count"),
    "not_a_number": ("# box_length 3\n0.5 0,5 0.5\n1.5 0.5 0.5\n", "not a number"),
    "one_particle": ("# box_length 3\n0.5 0.5 0.5\n", "fewer than 2 particles"),
    "header_only": ("# box_length 3\n", "fewer than 2 particles"),
}

# the line the problem is on, where there is one
TEXT_LINES = {"box_twice": 2, "nan_position": 2, "inf_radius": 2, "negative_radius": 3,
              "zero_radius": 2, "two_columns": 2, "four_columns": 2, "not_a_number": 2,
              "box_not_number": 1, "box_negative": 1}


@pytest.mark.parametrize("case", sorted(TEXT_CASES))
def test_malformed_text_file_names_file_and_problem(tmp_path, case):
    content, phrase = TEXT_CASES[case]
    path = tmp_path / f"bad_{case}.txt"
    path.write_text(content)
    with pytest.raises(PackingFileError) as info:
        read_packing(path)
    message = str(info.value)
    assert path.name in message
    assert phrase in message
    assert "\n" not in message
    if case in TEXT_LINES:
        assert f"line {TEXT_LINES[case]}:" in message


def test_missing_file_directory_empty_and_binary(tmp_path):
    cases = {
        tmp_path / "does_not_exist.nc": "no such file",
        tmp_path: "is a directory",
    }
    (tmp_path / "empty.txt").write_bytes(b"")
    cases[tmp_path / "empty.txt"] = "empty file"
    (tmp_path / "garbage.bin").write_bytes(bytes(range(256)) * 4)
    cases[tmp_path / "garbage.bin"] = "neither netCDF nor UTF-8 text"
    (tmp_path / "garbage.nc").write_bytes(b"\x00\x01 this is not netCDF")
    cases[tmp_path / "garbage.nc"] = "corrupt or truncated netCDF"
    for path, phrase in cases.items():
        with pytest.raises(PackingFileError) as info:
            read_packing(path)
        assert path.name in str(info.value) and phrase in str(info.value), (path, str(info.value))


def test_truncated_netcdf(tmp_path):
    write_packing(_random_packing(n=200), tmp_path / "full.nc")
    data = (tmp_path / "full.nc").read_bytes()
    (tmp_path / "truncated.nc").write_bytes(data[: len(data) // 2])
    with pytest.raises(PackingFileError, match="truncated.nc.*corrupt or truncated netCDF"):
        read_packing(tmp_path / "truncated.nc")


def _netcdf(path, variables, attrs):
    xr.Dataset(variables, attrs=attrs).to_netcdf(path, engine="netcdf4")
    return path


_POS = (("particle", "xy"), np.array([[0.5, 0.5], [1.5, 0.5], [1.0, 1.5]]))
_RAD = (("particle",), np.array([0.5, 0.5, 0.5]))

NETCDF_CASES = {
    "no_position": ({"radius": _RAD}, {"box_length": 3.0}, "no variable 'position'"),
    "no_radius": ({"position": _POS}, {"box_length": 3.0}, "no variable 'radius'"),
    "no_box": ({"position": _POS, "radius": _RAD}, {}, "missing global attribute 'box_length'"),
    "box_negative": ({"position": _POS, "radius": _RAD}, {"box_length": -1.0}, "must be positive"),
    "box_nan": ({"position": _POS, "radius": _RAD}, {"box_length": math.nan}, "not finite"),
    "box_string": ({"position": _POS, "radius": _RAD}, {"box_length": "big"}, "not a number"),
    "nan_position": ({"position": (_POS[0], np.array([[0.5, np.nan], [1.5, 0.5], [1, 1]])),
                      "radius": _RAD}, {"box_length": 3.0}, "non-finite position"),
    "inf_radius": ({"position": _POS, "radius": (("particle",), np.array([0.5, np.inf, 0.5]))},
                   {"box_length": 3.0}, "non-finite radius"),
    "negative_radius": ({"position": _POS, "radius": (("particle",), np.array([0.5, -0.5, 0.5]))},
                        {"box_length": 3.0}, "negative or zero radius"),
    "mismatched": ({"position": _POS, "radius": (("disk",), np.array([0.5, 0.5]))},
                   {"box_length": 3.0}, "mismatched array shapes"),
    "three_columns": ({"position": (("particle", "xyz"), np.ones((3, 3))), "radius": _RAD},
                      {"box_length": 3.0}, "position must have shape (N, 2)"),
    "one_particle": ({"position": (("particle", "xy"), np.ones((1, 2))),
                      "radius": (("particle",), np.ones(1))}, {"box_length": 3.0},
                     "fewer than 2 particles"),
    "contact_out_of_range": ({"position": _POS, "radius": _RAD,
                              "contacts": (("contact", "pair"), np.array([[0, 3]]))},
                             {"box_length": 3.0}, "contact indices out of range"),
    "rattler_wrong_length": ({"position": _POS, "radius": _RAD,
                              "rattler": (("other",), np.array([0, 1], dtype=np.int8))},
                             {"box_length": 3.0}, "mismatched array shapes"),
    "rattler_not_flag": ({"position": _POS, "radius": _RAD,
                          "rattler": (("particle",), np.array([0, 2, 0], dtype=np.int8))},
                         {"box_length": 3.0}, "rattler flags must be 0 or 1"),
    "pressure_string": ({"position": _POS, "radius": _RAD}, {"box_length": 3.0, "pressure": "low"},
                        "attribute 'pressure' is not a number"),
}


@pytest.mark.parametrize("case", sorted(NETCDF_CASES))
def test_malformed_netcdf_file_names_file_and_problem(tmp_path, case):
    variables, attrs, phrase = NETCDF_CASES[case]
    path = _netcdf(tmp_path / f"bad_{case}.nc", variables, attrs)
    with pytest.raises(PackingFileError) as info:
        read_packing(path)
    assert path.name in str(info.value)
    assert phrase in str(info.value)


# --------------------------------------------------------------------------- writing
def test_meta_bool_none_and_unsupported(tmp_path):
    packing = _random_packing()
    packing.meta = {"converged": True, "note": None, "label": "x"}
    write_packing(packing, tmp_path / "p.nc")
    back = read_packing(tmp_path / "p.nc")
    assert back.meta == {"converged": 1, "label": "x"}
    packing.meta = {"nested": {"a": 1}}
    target = tmp_path / "nested.nc"
    with pytest.raises(InputError, match="meta entry 'nested'"):
        write_packing(packing, target)
    # atomic: nothing left behind, neither the file nor a temporary
    assert not target.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.nc"]


@pytest.mark.parametrize("suffix", [".nc", ".txt"])
def test_writing_an_invalid_packing_fails_and_leaves_no_file(tmp_path, suffix):
    packing = _random_packing(full=False)
    packing.position[3, 0] = np.nan
    target = tmp_path / f"p{suffix}"
    with pytest.raises(InputError, match="non-finite position"):
        write_packing(packing, target)
    assert not any(tmp_path.iterdir())


def test_overwrite_replaces_file_atomically(tmp_path):
    target = tmp_path / "p.nc"
    write_packing(_random_packing(seed=1), target)
    second = _random_packing(seed=2)
    write_packing(second, target)
    _assert_same_geometry(read_packing(target), second)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.nc"]


@pytest.mark.parametrize("suffix", [".nc", ".txt"])
def test_unwritable_destination_is_an_input_error(tmp_path, suffix):
    (tmp_path / "a_file").write_text("not a directory")
    with pytest.raises(InputError, match="cannot write"):
        write_packing(_random_packing(), tmp_path / "a_file" / f"p{suffix}")
    (tmp_path / f"a_dir{suffix}").mkdir()
    with pytest.raises(InputError, match="cannot write"):
        write_packing(_random_packing(), tmp_path / f"a_dir{suffix}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_dir" + suffix, "a_file"]


# --------------------------------------------------------------------------- packings made elsewhere
# These depend on describe_packing/contact_geometry (pipeline.packing) to recompute
# contacts and pressure from positions and radii.


def _square_lattice_file(path, n_side=8, radius=0.5, spacing=0.98, offset=(-0.3, 0.2)):
    """A square crystal of equal disks written by hand, as another program would.

    With spacing a < 2 rho each disk overlaps its 4 lattice neighbours by
    delta = 2 rho - a (diagonal neighbours at a sqrt(2) > 2 rho do not touch),
    so z = 4 exactly, there are no rattlers and every force cancels by
    symmetry. There are M = 2N contacts, each of force k delta at distance a,
    so the virial pressure is p = sum(f r) / (2 L**2) = 2N k delta a / (2 N a**2)
    = k delta / a, and phi = pi rho**2 / a**2.
    """
    box = n_side * spacing
    lines = [f"# box_length {box!r}", "# square lattice written by hand; some positions outside [0, L)"]
    for i in range(n_side):
        for j in range(n_side):
            lines.append(f"{i * spacing + offset[0]!r} {j * spacing + offset[1]!r} {radius!r}")
    path.write_text("\n".join(lines) + "\n")
    delta = 2 * radius - spacing
    return {"n": n_side**2, "pressure": delta / spacing, "phi": math.pi * radius**2 / spacing**2}


def test_square_lattice_made_elsewhere_has_analytic_z_and_pressure(tmp_path):
    expected = _square_lattice_file(tmp_path / "square.txt")
    packing = read_packing(tmp_path / "square.txt")
    info = describe_packing(packing)
    assert info["N"] == expected["n"]
    assert info["rattlers"] == 0
    assert info["contacts"] == 2 * expected["n"]
    assert info["z"] == pytest.approx(4.0, abs=1e-12)
    assert info["delta_z"] == pytest.approx(0.0, abs=1e-12)
    assert info["pressure"] == pytest.approx(expected["pressure"], rel=1e-10)
    assert info["phi"] == pytest.approx(expected["phi"], rel=1e-12)
    assert info["residual"] < 1e-10


# --------------------------------------------------------------------------- committed test data
DATA = Path(__file__).parent / "data"
COMMITTED = sorted(DATA.glob("*.nc"))
_NAME = re.compile(r"(?P<dist>[a-z]+)_n(?P<n>\d+)_p(?P<p>[0-9.e+-]+)_seed(?P<seed>\d+)\.nc")


def test_committed_packings_are_there():
    assert len(COMMITTED) >= 3
    assert (DATA / "bidisperse_n64_p1e-3_seed0.txt").is_file()


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: p.name)
def test_committed_packing_recomputed_matches_stored(path):
    packing = read_packing(path)
    name = _NAME.fullmatch(path.name)
    assert name, path.name
    assert packing.n_particles == int(name["n"])
    assert packing.seed == int(name["seed"])
    assert packing.meta["distribution"] == name["dist"]
    assert packing.pressure == pytest.approx(float(name["p"]), rel=0.01)

    info = describe_packing(packing)  # ignores the stored fields: recomputed from geometry
    assert info["pressure"] == pytest.approx(packing.pressure, rel=1e-9)
    assert info["phi"] == pytest.approx(packing.phi, rel=1e-12)
    assert info["rattlers"] == int(packing.rattler.sum())
    assert info["residual"] < 1e-10 and packing.residual < 1e-10

    geometry = contact_geometry(packing)
    recomputed = {tuple(sorted(pair)) for pair in
                  zip(geometry.particle[geometry.i].tolist(), geometry.particle[geometry.j].tolist())}
    assert (packing.contacts[:, 0] < packing.contacts[:, 1]).all()
    assert recomputed == {tuple(pair) for pair in packing.contacts.tolist()}
    backbone = np.zeros(packing.n_particles, dtype=bool)
    backbone[geometry.particle] = True
    np.testing.assert_array_equal(~backbone, packing.rattler)

    # force balance, computed here from the stored contacts only: F_i = -sum_j f_ij n_ij
    i, j = packing.contacts.T
    rij = packing.position[j] - packing.position[i]
    rij -= packing.box_length * np.round(rij / packing.box_length)
    dist = np.hypot(rij[:, 0], rij[:, 1])
    force = packing.radius[i] + packing.radius[j] - dist
    assert (force > 0).all()
    net = np.zeros_like(packing.position)
    np.add.at(net, i, -(force / dist)[:, None] * rij)
    np.add.at(net, j, (force / dist)[:, None] * rij)
    assert np.abs(net).max() / force.mean() < 1e-10
    pressure = np.sum(force * dist) / (2 * packing.box_length**2)
    assert pressure == pytest.approx(packing.pressure, rel=1e-9)
    # every backbone particle keeps at least d + 1 = 3 contacts
    counts = np.bincount(packing.contacts.ravel(), minlength=packing.n_particles)
    assert (counts[~packing.rattler] >= 3).all() and (counts[packing.rattler] == 0).all()


def test_committed_text_copy_agrees_with_netcdf():
    netcdf = read_packing(DATA / "bidisperse_n64_p1e-3_seed0.nc")
    text = read_packing(DATA / "bidisperse_n64_p1e-3_seed0.txt")
    _assert_same_geometry(text, netcdf)
    assert describe_packing(text) == describe_packing(netcdf)
