"""Files on disk: atomic writes leave no partial file; datasets carry provenance."""

import os
import stat

import numpy as np
import pytest
import xarray as xr

import pipeline
from pipeline.errors import JamrheoWarning
from pipeline.storage import (
    COMPRESS_MIN_BYTES,
    DEFAULT_COMPRESSION,
    atomic_path,
    data_checksum,
    provenance,
    verify_checksum,
    write_dataset,
)

PROVENANCE_KEYS = {"jamrheo_version", "git_commit", "numpy_version", "scipy_version", "numba_version",
                   "pyamg_version", "created"}


class BoomError(Exception):
    pass


def test_atomic_path_writes_on_success(tmp_path):
    target = tmp_path / "sub" / "a.txt"  # the directory is created
    with atomic_path(target) as tmp:
        assert tmp.parent == target.parent and tmp != target
        tmp.write_text("complete")
        assert not target.exists()  # nothing under the final name until the block ends
    assert target.read_text() == "complete"
    assert os.listdir(target.parent) == ["a.txt"]


def test_atomic_path_leaves_no_partial_file_on_exception(tmp_path):
    target = tmp_path / "a.txt"
    with pytest.raises(BoomError):
        with atomic_path(target) as tmp:
            tmp.write_text("half")
            raise BoomError
    assert os.listdir(tmp_path) == []
    # an existing file is untouched by a failed rewrite
    target.write_text("old")
    with pytest.raises(BoomError):
        with atomic_path(target) as tmp:
            tmp.write_text("new but partial")
            raise BoomError
    assert target.read_text() == "old"
    assert os.listdir(tmp_path) == ["a.txt"]


def test_atomic_path_gives_the_permissions_of_open(tmp_path):
    with atomic_path(tmp_path / "atomic.txt") as tmp:
        tmp.write_text("x")
    (tmp_path / "plain.txt").write_text("x")
    mode = stat.S_IMODE(os.stat(tmp_path / "atomic.txt").st_mode)
    assert mode == stat.S_IMODE(os.stat(tmp_path / "plain.txt").st_mode)


def test_provenance_keys():
    prov = provenance()
    assert set(prov) == PROVENANCE_KEYS
    assert prov["jamrheo_version"] == pipeline.__version__
    assert prov["numpy_version"] == np.__version__
    assert all(isinstance(v, str) and v for v in prov.values())


def test_write_dataset_adds_provenance_and_cleans_attributes(tmp_path):
    ds = xr.Dataset({"x": ("i", np.arange(3.0))},
                    attrs={"flag": True, "nothing": None, "jamrheo_version": "mine"})
    write_dataset(ds, tmp_path / "d.nc")
    assert ds.attrs == {"flag": True, "nothing": None, "jamrheo_version": "mine"}  # input untouched
    with xr.open_dataset(tmp_path / "d.nc") as back:
        assert set(back.attrs) >= PROVENANCE_KEYS
        assert back.attrs["jamrheo_version"] == "mine"  # attributes already set win
        assert back.attrs["flag"] == 1 and "nothing" not in back.attrs
        np.testing.assert_array_equal(back["x"].values, ds["x"].values)
    assert os.listdir(tmp_path) == ["d.nc"]


def test_write_dataset_failure_leaves_no_file(tmp_path):
    bad = xr.Dataset({"x": ("i", np.arange(3.0))}, attrs={"unstorable": {"a": 1}})  # netCDF has no dict attributes
    with pytest.raises(TypeError):
        write_dataset(bad, tmp_path / "d.nc")
    assert os.listdir(tmp_path) == []


def test_write_dataset_compresses_losslessly_and_takes_encoding_overrides(tmp_path):
    rng = np.random.default_rng(0)
    ds = xr.Dataset({"smooth": ("i", np.linspace(0.0, 1.0, 20_000)),
                     "noise": ("i", rng.standard_normal(20_000)),
                     "flag": ("i", np.arange(20_000) % 3 == 0),
                     "name": ((), "text")},
                    coords={"i": np.arange(20_000)})
    write_dataset(ds, tmp_path / "z.nc")
    write_dataset(ds, tmp_path / "raw.nc", encoding={k: {"zlib": False, "shuffle": False}
                                                      for k in ("smooth", "noise", "flag", "i")})
    with xr.open_dataset(tmp_path / "z.nc") as z, xr.open_dataset(tmp_path / "raw.nc") as raw:
        for name in ("smooth", "noise", "flag", "i"):
            np.testing.assert_array_equal(z[name].values, ds[name].values)  # bit for bit
            assert z[name].dtype == ds[name].dtype
            assert z[name].encoding["zlib"] and z[name].encoding["complevel"] == 4 and z[name].encoding["shuffle"]
            assert not raw[name].encoding["zlib"]
        assert str(z["name"].values) == "text"
    assert (tmp_path / "z.nc").stat().st_size < 0.75 * (tmp_path / "raw.nc").stat().st_size
    # an override keeps the other defaults; a variable's own value encoding (_FillValue) is kept
    ds["smooth"].encoding = {"_FillValue": None, "contiguous": True, "source": "elsewhere"}
    write_dataset(ds, tmp_path / "c.nc", encoding={"smooth": {"chunksizes": (1000,)}})
    with xr.open_dataset(tmp_path / "c.nc") as c:
        assert c["smooth"].encoding["chunksizes"] == (1000,) and c["smooth"].encoding["zlib"]
        assert "_FillValue" not in c["smooth"].attrs and "_FillValue" not in c["smooth"].encoding
    with pytest.raises(ValueError, match="not in the dataset: absent"):
        write_dataset(ds, tmp_path / "bad.nc", encoding={"absent": {"zlib": False}})
    assert not (tmp_path / "bad.nc").exists()


def test_checksum_detects_changed_data_and_ignores_the_storage_layout(tmp_path):
    values = np.arange(1.0, 1001.0)
    ds = xr.Dataset({"x": ("i", values)}, attrs={"created": "fixed"})
    write_dataset(ds, tmp_path / "z.nc")
    write_dataset(ds, tmp_path / "raw.nc", encoding={"x": {"zlib": False, "shuffle": False}})
    assert verify_checksum(tmp_path / "z.nc") and verify_checksum(tmp_path / "raw.nc")
    # the digest hashes what a reader gets back, not how it is stored
    assert data_checksum(tmp_path / "z.nc") == data_checksum(tmp_path / "raw.nc")
    # flip one byte of one stored value (uncompressed, so the file still opens)
    blob = bytearray((tmp_path / "raw.nc").read_bytes())
    at = blob.find(np.float64(500.0).tobytes())
    assert at > 0
    blob[at + 7] ^= 0x01
    (tmp_path / "raw.nc").write_bytes(bytes(blob))
    with xr.open_dataset(tmp_path / "raw.nc") as back:
        assert back["x"].values[499] != 500.0  # readable, silently different
    assert verify_checksum(tmp_path / "raw.nc") is False
    # a file without a checksum cannot be verified
    write_dataset(ds, tmp_path / "plain.nc", checksum=False)
    assert verify_checksum(tmp_path / "plain.nc") is None


def test_small_variables_stay_contiguous_and_uncompressed(tmp_path):
    # a chunked (zlib) variable costs ~2 kB of index: on a few hundred values (36 frequencies of
    # a task file, a 1000-mode spectrum) compression makes the file larger, not smaller
    rng = np.random.default_rng(1)
    for n in (36, COMPRESS_MIN_BYTES // 8 - 1):
        small = xr.Dataset({f"x{k}": ("i", np.sort(rng.lognormal(size=n))) for k in range(4)})
        write_dataset(small, tmp_path / "s.nc")
        write_dataset(small, tmp_path / "z.nc", encoding={f"x{k}": dict(DEFAULT_COMPRESSION) for k in range(4)})
        with xr.open_dataset(tmp_path / "s.nc") as back:
            assert not back["x0"].encoding["zlib"] and back["x0"].encoding["contiguous"]
            np.testing.assert_array_equal(back["x0"].values, small["x0"].values)
        assert (tmp_path / "s.nc").stat().st_size < (tmp_path / "z.nc").stat().st_size


def test_checksum_covers_the_global_and_variable_attributes(tmp_path):
    """A dos task file's n_modes normalises D(s) in the merge: changing an attribute must fail verification."""
    import netCDF4

    from pipeline.tasks import task_file_is_valid

    ds = xr.Dataset({"count": ("s", np.arange(1.0, 13.0), {"units": "1"})},
                    attrs={"n_modes": 127, "method": "dense", "task_key": "k1"})
    write_dataset(ds, tmp_path / "d.nc")
    assert verify_checksum(tmp_path / "d.nc") is True
    for target, name, value in ((None, "n_modes", 125), (None, "method", "slq"), ("count", "units", "s"),
                                (None, "added", 1.0)):
        path = tmp_path / f"{name}.nc"
        path.write_bytes((tmp_path / "d.nc").read_bytes())
        with netCDF4.Dataset(path, "a") as nc:
            (nc if target is None else nc.variables[target]).setncattr(name, value)
        assert verify_checksum(path) is False, name
        with pytest.warns(JamrheoWarning, match="do not match their checksum"):
            assert not task_file_is_valid(path, "k1")
    # rewriting the same attributes in place leaves the file verified
    with netCDF4.Dataset(tmp_path / "d.nc", "a") as nc:
        nc.setncattr("n_modes", 127)
    assert verify_checksum(tmp_path / "d.nc") is True
