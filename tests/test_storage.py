"""Files on disk: atomic writes leave no partial file; datasets carry provenance."""

import os
import stat

import numpy as np
import pytest
import xarray as xr

import pipeline
from pipeline.storage import atomic_path, provenance, write_dataset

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
