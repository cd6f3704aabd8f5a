"""Tests of pipeline.exchange: packings through extended XYZ, HOOMD GSD and LAMMPS data, and their errors.

Round trips are property-based (hypothesis) and checked against the real
readers of the field's tools (``ase.io.read``, ``gsd.hoomd.open``).
"""

from __future__ import annotations

import logging
import math
import tempfile
from pathlib import Path

import ase
import ase.io
import gsd.hoomd
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.errors import InputError, PackingFileError
from pipeline.exchange import (
    EXCHANGE_SUFFIXES,
    read_exchange,
    read_gsd,
    write_exchange,
    write_gsd,
)
from pipeline.packing import Packing, contact_exponent_of

FAST = settings(max_examples=25, deadline=None)

# ----------------------------------------------------------------------------- strategies
_TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc", "Cf", "Zl", "Zp")), max_size=12)
_TRICKY = st.sampled_from(["12", "T", "F", "1.5", "nan", 'say "hi"', "back\\slash", "a b=c", "# not a comment",
                           "", " padded ", "{1 2}", "[x]", "meta_x=1"])
_SCALARS = st.one_of(st.booleans(), st.integers(-2**70, 2**70), st.floats(), _TEXT, _TRICKY)
_KEYS = st.from_regex(r"[A-Za-z_][A-Za-z0-9_.-]{0,10}", fullmatch=True)


@st.composite
def packings(draw, with_network=False):
    n = draw(st.integers(2, 8))
    box = draw(st.floats(0.5, 1e4))
    coord = st.floats(0.0, box, exclude_max=True)
    position = np.array(draw(st.lists(st.tuples(coord, coord), min_size=n, max_size=n)), dtype=np.float64)
    radius = np.array(draw(st.lists(st.floats(1e-6 * box, box / 4), min_size=n, max_size=n)))
    meta = draw(st.dictionaries(_KEYS, _SCALARS, max_size=4))
    if draw(st.booleans()):
        meta["pressure_control"] = draw(st.one_of(_TEXT, _TRICKY))
    packing = Packing(
        position=position, radius=radius, box_length=box,
        pressure=draw(st.none() | st.floats()), phi=draw(st.none() | st.floats(0, 1)),
        residual=draw(st.none() | st.floats(0, 1)), seed=draw(st.none() | st.integers(0, 2**80)),
        n_iterations=draw(st.none() | st.integers(0, 2**31)), meta=meta)
    if with_network:
        pair = st.tuples(st.integers(0, n - 1), st.integers(0, n - 1))
        pairs = draw(st.lists(pair, max_size=6))
        packing.contacts = np.array(pairs, dtype=np.int64).reshape(-1, 2)
        packing.rattler = np.array(draw(st.lists(st.booleans(), min_size=n, max_size=n)))
    return packing


def _same(a, b) -> bool:
    """Equal values of the same type (NaN equals NaN)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


def _assert_same_fields(back: Packing, packing: Packing):
    for key in ("pressure", "phi", "residual", "seed", "n_iterations"):
        expected = getattr(packing, key)
        got = getattr(back, key)
        assert (got is None) if expected is None else _same(got, expected), (key, got, expected)
    assert set(back.meta) == set(packing.meta)
    for key, value in packing.meta.items():
        assert _same(back.meta[key], value), (key, back.meta[key], value)


def _assert_exact_geometry(back: Packing, packing: Packing):
    assert back.box_length == packing.box_length
    assert back.position.dtype == np.float64 and back.radius.dtype == np.float64
    np.testing.assert_array_equal(back.position, packing.position)
    np.testing.assert_array_equal(back.radius, packing.radius)


def _periodic_error(a, b, box):
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return np.abs(d - box * np.round(d / box))


# ----------------------------------------------------------------------------- round trips
@FAST
@given(packing=packings())
def test_xyz_round_trip_exact_and_read_by_ase(packing):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pk.xyz"
        write_exchange(packing, path)
        back = read_exchange(path)
        atoms = ase.io.read(path)
    _assert_exact_geometry(back, packing)
    _assert_same_fields(back, packing)
    assert back.contacts is None and back.rattler is None
    # what ASE sees: the same positions (z = 0), radii, a periodic x-y cell
    np.testing.assert_array_equal(atoms.positions[:, :2], packing.position)
    np.testing.assert_array_equal(atoms.positions[:, 2], 0.0)
    np.testing.assert_array_equal(atoms.arrays["radius"], packing.radius)
    cell = np.asarray(atoms.cell)
    assert cell[0, 0] == cell[1, 1] == packing.box_length
    assert cell[2, 2] == 2 * packing.radius.max()
    assert np.count_nonzero(cell) == 3
    assert atoms.pbc.tolist() == [True, True, False]
    if packing.pressure is not None and math.isfinite(packing.pressure):
        assert float(atoms.info["pressure"]) == packing.pressure
    if packing.seed is not None and packing.seed < 2**63:
        assert int(atoms.info["seed"]) == packing.seed


@FAST
@given(packing=packings())
def test_lammps_data_round_trip_exact(packing):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pk.data"
        write_exchange(packing, path)
        text = path.read_text()
        back = read_exchange(path)
    _assert_exact_geometry(back, packing)
    _assert_same_fields(back, packing)
    n = packing.n_particles
    lines = text.splitlines()
    assert f"{n} atoms" in lines and "1 atom types" in lines and "Atoms # sphere" in lines
    assert max(len(line.encode()) for line in lines) < 256  # LAMMPS's line buffer
    atoms = lines[lines.index("Atoms # sphere") + 2:]
    assert len(atoms) == n
    columns = np.array([line.split() for line in atoms], dtype=np.float64)
    np.testing.assert_array_equal(columns[:, 0], np.arange(1, n + 1))
    np.testing.assert_array_equal(columns[:, 2], 2 * packing.radius)  # diameter
    np.testing.assert_array_equal(columns[:, 4:6], packing.position)
    np.testing.assert_array_equal(columns[:, 6], 0.0)


@FAST
@given(packing=packings(with_network=True))
def test_gsd_round_trip_exact_and_read_by_gsd(packing):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pk.gsd"
        write_exchange(packing, path)
        back = read_exchange(path)
        with gsd.hoomd.open(path, "r") as trajectory:
            assert len(trajectory) == 1
            frame = trajectory[0]
    _assert_exact_geometry(back, packing)
    _assert_same_fields(back, packing)
    np.testing.assert_array_equal(back.contacts, packing.contacts)
    np.testing.assert_array_equal(back.rattler, packing.rattler)
    assert "position_precision" not in back.meta
    # what HOOMD sees: a 2d frame, float32 fields, centred positions
    box = packing.box_length
    assert frame.configuration.dimensions == 2
    np.testing.assert_array_equal(frame.configuration.box, np.float32([box, box, 0, 0, 0, 0]))
    assert frame.particles.N == packing.n_particles
    assert frame.particles.position.dtype == np.float32 and frame.particles.diameter.dtype == np.float32
    xyz = frame.particles.position
    half = np.float32(box) / 2
    assert (xyz[:, :2] >= -half).all() and (xyz[:, :2] < half).all()
    np.testing.assert_array_equal(xyz[:, 2], 0)
    assert _periodic_error(xyz[:, :2] + 0.5 * box, packing.position, box).max() <= 2**-23 * box
    np.testing.assert_allclose(frame.particles.diameter, 2 * packing.radius, rtol=2**-23)
    assert list(frame.particles.types) == ["A"]
    np.testing.assert_array_equal(frame.particles.typeid, 0)
    np.testing.assert_array_equal(frame.log["jamrheo/position"], packing.position)


@FAST
@given(packing=packings())
def test_gsd_float32_fields_only(packing):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pk.gsd"
        write_gsd(packing, path, float64_copy=False)
        back = read_gsd(path)
    box = packing.box_length
    assert back.box_length == float(np.float32(box))
    assert _periodic_error(back.position, packing.position, box).max() <= 2**-23 * box
    assert (back.position >= 0).all() and (back.position < back.box_length).all()
    np.testing.assert_allclose(back.radius, packing.radius, rtol=2**-24)
    assert back.meta == {"position_precision": "float32"}
    assert back.pressure is None and back.contacts is None


def test_gsd_appended_frame_falls_back_to_float32(tmp_path, caplog):
    """Frame 0's float64 log chunks are served for later frames too: they must not be trusted there."""
    packing = Packing(position=np.array([[0.5, 0.5], [2.25, 1.0], [3.0, 3.5]]), radius=np.array([0.5, 0.6, 0.7]),
                      box_length=4.0, pressure=1e-3, meta={"z": 4.0})
    path = tmp_path / "traj.gsd"
    write_gsd(packing, path)
    with gsd.hoomd.open(path, "r+") as trajectory:
        frame = trajectory[0]
        frame.particles.position = frame.particles.position + np.float32([0.125, 0, 0])
        frame.log = {}
        trajectory.append(frame)
    with gsd.hoomd.open(path, "r") as trajectory:  # the premise: gsd hands frame 0's log to frame 1
        np.testing.assert_array_equal(trajectory[1].log["jamrheo/position"], packing.position)
    with caplog.at_level(logging.WARNING, logger="pipeline.exchange"):
        back = read_exchange(path)
    assert "do not match" in caplog.text
    np.testing.assert_allclose(back.position, packing.position + [0.125, 0], atol=1e-6)
    assert back.meta == {"position_precision": "float32"} and back.pressure is None


@pytest.mark.parametrize("how", [".xyz", ".data", ".gsd", "plain .gsd", "changed .gsd"])
def test_a_hertzian_packing_never_reads_back_as_harmonic(tmp_path, how):
    """The contact law (meta contact_exponent, alpha = 5/2) survives every format, the float32-only GSD too."""
    packing = Packing(position=np.array([[0.5, 0.5], [2.25, 1.0], [3.0, 3.5]]), radius=np.array([0.5, 0.6, 0.7]),
                      box_length=4.0, pressure=1e-3, meta={"contact_exponent": 2.5})
    path = tmp_path / ("pk" + how.split()[-1])
    if how == ".xyz" or how == ".data":
        write_exchange(packing, path)
    else:
        write_gsd(packing, path, float64_copy=how == ".gsd")
    if how == "changed .gsd":  # a frame whose float64 copies no longer match: read from the float32 fields
        with gsd.hoomd.open(path, "r+") as trajectory:
            frame = trajectory[0]
            frame.particles.position = frame.particles.position + np.float32([0.125, 0, 0])
            trajectory.append(frame)
    back = read_exchange(path)
    assert contact_exponent_of(back) == 2.5
    harmonic = Packing(position=packing.position, radius=packing.radius, box_length=4.0)
    write_gsd(harmonic, tmp_path / "h.gsd", float64_copy=False)
    with gsd.hoomd.open(tmp_path / "h.gsd", "r") as trajectory:  # a harmonic plain file stays plain HOOMD
        assert not any(key.startswith("jamrheo/") for key in trajectory[0].log)


def test_a_malformed_contact_exponent_chunk_is_refused(tmp_path):
    path = tmp_path / "bad.gsd"
    frame = _gsd_frame()
    frame.log["jamrheo/contact_exponent"] = np.array([7.0])
    with gsd.hoomd.open(path, "w") as trajectory:
        trajectory.append(frame)
    with pytest.raises(PackingFileError, match="contact_exponent") as info:
        read_exchange(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_meta_that_is_not_scalar(tmp_path):
    packing = Packing(position=np.array([[0.5, 0.5], [2.0, 2.0]]), radius=np.array([0.5, 0.7]), box_length=5.0,
                      meta={"radii": [0.5, 0.7], "sizes": np.array([1, 2]), "none": None, "ok": 1,
                            "bad key": 2, "multi": "two\nlines", "pressure_control": "FIRE"})
    for suffix in (".xyz", ".data"):
        write_exchange(packing, tmp_path / f"pk{suffix}")
        assert read_exchange(tmp_path / f"pk{suffix}").meta == {"ok": 1, "pressure_control": "FIRE"}
    write_exchange(packing, tmp_path / "pk.gsd")
    assert read_exchange(tmp_path / "pk.gsd").meta == {
        "radii": [0.5, 0.7], "sizes": [1, 2], "none": None, "ok": 1, "bad key": 2, "multi": "two\nlines",
        "pressure_control": "FIRE"}
    assert 'protocol="FIRE"' in (tmp_path / "pk.xyz").read_text()


# ----------------------------------------------------------------------------- foreign files
def test_reads_what_ase_writes(tmp_path):
    rng = np.random.default_rng(3)
    box = 6.5
    xy = rng.random((5, 2)) * box
    atoms = ase.Atoms("Ar5", positions=np.column_stack([xy, np.zeros(5)]), cell=[box, box, 1.0],
                      pbc=[True, True, False])
    atoms.new_array("radius", 0.4 + 0.2 * rng.random(5))
    atoms.info["pressure"] = 2.5e-3
    atoms.info["note"] = "from ase"
    path = tmp_path / "ase.xyz"
    ase.io.write(path, atoms, format="extxyz")
    back = read_exchange(path)
    np.testing.assert_allclose(back.position, xy, atol=1e-7)
    np.testing.assert_allclose(back.radius, atoms.arrays["radius"], atol=1e-7)
    assert back.box_length == box and back.pressure == 2.5e-3 and back.meta["note"] == "from ase"


# output of LAMMPS (22 Jul 2025) write_data for 2d atom_style sphere: box centred on 0, image flags,
# a Velocities section; atoms listed out of id order here
LAMMPS_WRITE_DATA = """\
LAMMPS data file via write_data, version 22 Jul 2025, timestep = 0, units = lj

3 atoms
2 atom types

-2.5 2.5 xlo xhi
-2.5 2.5 ylo yhi
-0.5 0.5 zlo zhi

Atoms # sphere

2 2 1.4 0.3644314868804665 -1.75 2 0 0 0 0
1 1 1 1 0.25 0.5 0 0 0 0
3 1 1 1 2.25 -2.25 0 1 -1 0

Velocities

1 0 0 0 0 0 0
2 0 0 0 0 0 0
3 0 0 0 0 0 0
"""


def test_reads_lammps_write_data(tmp_path):
    path = tmp_path / "lmp.data"
    path.write_text(LAMMPS_WRITE_DATA)
    back = read_exchange(path)
    assert back.box_length == 5.0
    np.testing.assert_array_equal(back.position, [[2.75, 3.0], [0.75, 4.5], [4.75, 0.25]])
    np.testing.assert_array_equal(back.radius, [0.5, 0.7, 0.5])
    assert back.meta == {} and back.pressure is None


def test_reads_a_plain_hoomd_frame(tmp_path):
    frame = gsd.hoomd.Frame()
    frame.configuration.dimensions = 2
    frame.configuration.box = [4, 4, 0, 0, 0, 0]
    frame.particles.N = 2
    frame.particles.position = np.float32([[-2, -1.5, 0], [1.5, 1.75, 0]])
    frame.particles.diameter = np.float32([1.0, 1.25])
    path = tmp_path / "hoomd.gsd"
    with gsd.hoomd.open(path, "w") as trajectory:
        trajectory.append(frame)
    back = read_exchange(path)
    np.testing.assert_array_equal(back.position, [[0, 0.5], [3.5, 3.75]])
    np.testing.assert_array_equal(back.radius, [0.5, 0.625])
    assert back.box_length == 4.0 and back.meta == {"position_precision": "float32"}


# ----------------------------------------------------------------------------- malformed files
def _small_packing() -> Packing:
    return Packing(position=np.array([[0.5, 0.5], [2.0, 2.0], [3.0, 1.0]]), radius=np.array([0.5, 0.7, 0.6]),
                   box_length=5.0, pressure=1e-3, seed=4)


def _edit(tmp_path, suffix, edit) -> Path:
    path = tmp_path / f"pk{suffix}"
    write_exchange(_small_packing(), path)
    path.write_text(edit(path.read_text()))
    return path


def _drop_last_line(text):
    return "\n".join(text.splitlines()[:-1]) + "\n"


XYZ_CASES = {
    "truncated": (_drop_last_line, "truncated"),
    "count too large": (lambda t: t.replace("3\n", "4\n", 1), "truncated"),
    "count too small": (lambda t: t.replace("3\n", "2\n", 1), "particle count"),
    "missing box": (lambda t: t.replace('Lattice="5 0 0 0 5 0 0 0 1.3999999999999999" ', ""), "missing box"),
    "not square": (lambda t: t.replace('Lattice="5 0 0 0 5', 'Lattice="5 0 0 0 6'), "not a square box"),
    "not periodic": (lambda t: t.replace('pbc="T T F"', 'pbc="F F F"'), "not a periodic"),
    "no radius": (lambda t: t.replace(":radius:R:1", ":r:R:1"), "no radius column"),
    "wrong columns": (lambda t: t.replace(" 0 0.5\n", " 0\n", 1), "wrong column count"),
    "not a number": (lambda t: t.replace("X 0.5", "X zero", 1), "not a number"),
    "unterminated quote": (lambda t: t.replace('pbc="T T F"', 'pbc="T T F'), "unterminated"),
    "bad seed": (lambda t: t.replace("seed=4", "seed=4.5"), "seed is not an integer"),
    "3d, not a cube": (lambda t: t.replace('pbc="T T F"', 'pbc="T T T"').replace("X 0.5 0.5 0 ", "X 0.5 0.5 1 "),
                       "cubic box"),
    "3d, not periodic in z (pbc F)": (lambda t: t.replace("X 0.5 0.5 0 ", "X 0.5 0.5 1 "), "not periodic in z"),
    "negative radius": (lambda t: t.replace(" 0.5\n", " -0.5\n", 1), "radius"),
    "empty": (lambda t: "", "empty file"),
}

DATA_CASES = {
    "truncated": (_drop_last_line, "truncated"),
    "count too large": (lambda t: t.replace("3 atoms", "4 atoms"), "wrong count"),
    "count too small": (lambda t: t.replace("3 atoms", "2 atoms"), "wrong count"),
    "missing box": (lambda t: t.replace("0 5 xlo xhi\n", ""), "missing box"),
    "missing count": (lambda t: t.replace("3 atoms\n", ""), "missing atom count"),
    "not square": (lambda t: t.replace("0 5 ylo yhi", "0 6 ylo yhi"), "not a square box"),
    "triclinic": (lambda t: t.replace("zlo zhi\n", "zlo zhi\n0.5 0 0 xy xz yz\n"), "triclinic"),
    "wrong columns": (lambda t: t.replace("2 1 1.3999999999999999 1 2 2 0", "2 1 1.4 1 2 2"), "wrong column count"),
    "not a number": (lambda t: t.replace(" 1 0.5 0.5 0", " 1 x 0.5 0"), "not a number"),
    "other style": (lambda t: t.replace("Atoms # sphere", "Atoms # atomic"), "atom_style 'atomic'"),
    "no atoms section": (lambda t: t.split("Atoms")[0], "no Atoms section"),
    "duplicate id": (lambda t: t.replace("\n2 1 ", "\n1 1 "), "appears twice"),
    "bad metadata": (lambda t: t.replace("seed=4", 'seed="four"'), "seed is not an integer"),
    "empty": (lambda t: "  \n", "empty file"),
    "3d, not a cube": (lambda t: t.replace(" 1 0.5 0.5 0", " 1 0.5 0.5 0.25"), "not a cube"),
}


@pytest.mark.parametrize("case", sorted(XYZ_CASES))
def test_malformed_xyz(tmp_path, case):
    edit, message = XYZ_CASES[case]
    path = _edit(tmp_path, ".xyz", edit)
    with pytest.raises(PackingFileError, match=message) as info:
        read_exchange(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize("case", sorted(DATA_CASES))
def test_malformed_lammps_data(tmp_path, case):
    edit, message = DATA_CASES[case]
    path = _edit(tmp_path, ".data", edit)
    with pytest.raises(PackingFileError, match=message) as info:
        read_exchange(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def _gsd_frame(**changes):
    frame = gsd.hoomd.Frame()
    frame.configuration.dimensions = changes.get("dimensions", 2)
    frame.configuration.box = changes.get("box", [4, 4, 0, 0, 0, 0])
    frame.particles.N = 2
    frame.particles.position = changes.get("position", np.float32([[0, 0, 0], [1, 1, 0]]))
    return frame


@pytest.mark.parametrize("case, message", [
    ("truncated", "cannot read as a HOOMD GSD file"),
    ("junk", "cannot read as a HOOMD GSD file"),
    ("empty", "cannot read as a HOOMD GSD file"),
    ("3d", "not a cubic box"),
    ("4d", "not a 2d or 3d frame"),
    ("z", "not a 2d frame"),
    ("rectangle", "not a square box"),
    ("tilted", "tilted"),
    ("one particle", "fewer than 2 particles"),
])
def test_malformed_gsd(tmp_path, case, message):
    path = tmp_path / "bad.gsd"
    if case in ("truncated", "junk", "empty"):
        write_gsd(_small_packing(), path)
        data = path.read_bytes()
        path.write_bytes({"truncated": data[: len(data) // 2], "junk": b"not a gsd file" * 10, "empty": b""}[case])
    else:
        frame = {"3d": lambda: _gsd_frame(dimensions=3),
                 "4d": lambda: _gsd_frame(dimensions=4),
                 "z": lambda: _gsd_frame(position=np.float32([[0, 0, 0], [1, 1, 0.5]])),
                 "rectangle": lambda: _gsd_frame(box=[4, 5, 0, 0, 0, 0]),
                 "tilted": lambda: _gsd_frame(box=[4, 4, 0, 0.5, 0, 0]),
                 "one particle": lambda: _gsd_frame()}[case]()
        if case == "one particle":
            frame.particles.N = 1
            frame.particles.position = np.float32([[0, 0, 0]])
        with gsd.hoomd.open(path, "w") as trajectory:
            trajectory.append(frame)
    with pytest.raises(PackingFileError, match=message) as info:
        read_exchange(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


# ----------------------------------------------------------------------------- dispatch and writing
def test_suffixes_and_dispatch(tmp_path):
    assert set(EXCHANGE_SUFFIXES) == {".xyz", ".extxyz", ".gsd", ".data"}
    packing = _small_packing()
    for name in ("PK.XYZ", "pk.extxyz", "pk.GSD", "pk.Data"):
        write_exchange(packing, tmp_path / name)
        _assert_exact_geometry(read_exchange(tmp_path / name), packing)
    with pytest.raises(InputError, match=r"not an exchange format.*'\.txt'"):
        write_exchange(packing, tmp_path / "pk.txt")
    with pytest.raises(PackingFileError, match=r"pk\.nc: not an exchange format"):
        read_exchange(tmp_path / "pk.nc")
    for name in ("missing.xyz", "missing.gsd", "missing.data"):
        with pytest.raises(PackingFileError, match=f"{name}: no such file"):
            read_exchange(tmp_path / name)


@pytest.mark.parametrize("suffix", [".xyz", ".gsd", ".data"])
def test_write_errors_leave_nothing_behind(tmp_path, suffix):
    bad = Packing(position=np.array([[0.5, 0.5], [np.nan, 1.0]]), radius=np.array([0.5, 0.5]), box_length=4.0)
    with pytest.raises(InputError, match=f"cannot write .*pk{suffix}: non-finite position"):
        write_exchange(bad, tmp_path / f"pk{suffix}")
    (tmp_path / "file").write_text("in the way")
    with pytest.raises(InputError, match="cannot write"):
        write_exchange(_small_packing(), tmp_path / "file" / f"pk{suffix}")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


# ----------------------------------------------------------------------------- spheres (d = 3)
def _sphere_packing(seed=0, n=6):
    rng = np.random.default_rng(seed)
    box = 5.0 + rng.random()
    return Packing(position=rng.random((n, 3)) * box, radius=0.3 + 0.2 * rng.random(n), box_length=box,
                   pressure=1e-4, seed=seed, meta={"contact_exponent": 2.5, "distribution": "polydisperse"})


@pytest.mark.parametrize("suffix", [".xyz", ".data", ".gsd"])
def test_sphere_round_trip_exact_and_refused_as_disks(tmp_path, suffix):
    packing = _sphere_packing()
    path = tmp_path / ("pk" + suffix)
    write_exchange(packing, path)
    back = read_exchange(path)
    assert back.dim == 3 and back.box_length == packing.box_length
    np.testing.assert_array_equal(back.position, packing.position)
    np.testing.assert_array_equal(back.radius, packing.radius)
    assert back.pressure == 1e-4 and back.meta["contact_exponent"] == 2.5
    assert read_exchange(path, dim=3).dim == 3
    with pytest.raises(PackingFileError, match="a 3d packing \\(spheres\\), expected a 2d one") as info:
        read_exchange(path, dim=2)
    assert str(path) in str(info.value) and "\n" not in str(info.value)
    disks = tmp_path / ("disks" + suffix)
    write_exchange(_small_packing(), disks)
    assert read_exchange(disks).dim == 2
    with pytest.raises(PackingFileError, match="a 2d packing \\(disks\\), expected a 3d one"):
        read_exchange(disks, dim=3)


def test_spheres_as_the_field_reads_them(tmp_path):
    """ASE sees a periodic cube and the z column; HOOMD a 3d frame in a cube; float32 fields keep d = 3."""
    packing = _sphere_packing(seed=2)
    box = packing.box_length
    write_exchange(packing, tmp_path / "pk.xyz")
    atoms = ase.io.read(tmp_path / "pk.xyz")
    assert atoms.pbc.tolist() == [True, True, True]
    np.testing.assert_array_equal(atoms.cell.array, np.diag([box] * 3))
    np.testing.assert_array_equal(atoms.positions, packing.position)
    write_gsd(packing, tmp_path / "plain.gsd", float64_copy=False)
    with gsd.hoomd.open(tmp_path / "plain.gsd", "r") as trajectory:
        frame = trajectory[0]
        assert frame.configuration.dimensions == 3
        np.testing.assert_array_equal(frame.configuration.box[:3], np.float32([box] * 3))
        assert np.ptp(frame.particles.position[:, 2]) > 0
    back = read_gsd(tmp_path / "plain.gsd")
    assert back.dim == 3 and back.meta["contact_exponent"] == 2.5
    assert _periodic_error(back.position, packing.position, box).max() <= 2**-23 * box


def test_disks_written_by_ase_with_pbc_everywhere_stay_disks(tmp_path):
    atoms = ase.Atoms("X2", positions=[[0.5, 0.5, 0.7], [2.0, 2.5, 0.7]], cell=[4, 4, 2], pbc=True)
    atoms.arrays["radius"] = np.array([0.5, 0.6])
    ase.io.write(tmp_path / "disks.xyz", atoms, format="extxyz")
    back = read_exchange(tmp_path / "disks.xyz", dim=2)
    assert back.dim == 2 and back.position.tolist() == [[0.5, 0.5], [2.0, 2.5]]
