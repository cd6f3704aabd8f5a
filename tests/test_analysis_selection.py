"""Reading the study datasets (pipeline.analysis.selection): beta slices, required variables, Delta z."""

import numpy as np
import pytest
import xarray as xr

from pipeline.analysis.selection import has_beta, packing_delta_z, require_variables, select_beta
from pipeline.errors import AnalysisError


@pytest.fixture
def ds():
    return xr.Dataset({"G0": ("beta", [1.0, 2.0, 3.0])}, coords={"beta": [0.0, 0.1, 1.0]})


def test_select_beta_slices_and_keeps_dim_on_request(ds):
    assert float(select_beta(ds, 1.0)["G0"]) == 3.0
    assert float(select_beta(ds, 0.1 * (1 + 1e-12))["G0"]) == 2.0     # matched within the tolerance
    kept = select_beta(ds, 0.0, keep_dim=True)
    assert kept.sizes["beta"] == 1 and kept["beta"].values.tolist() == [0.0]
    assert select_beta(ds.isel(beta=0), 5.0) is not None               # no beta dimension: unchanged
    with pytest.raises(AnalysisError, match=r"beta = 0.5 is not in the dataset \(betas: 0, 0.1, 1\)"):
        select_beta(ds, 0.5)


def test_has_beta(ds):
    assert has_beta(ds, 0.0) and has_beta(ds, 1.0) and not has_beta(ds, 0.5)
    assert not has_beta(None, 1.0) and not has_beta(ds.drop_vars("beta"), 1.0)


def test_require_variables_and_delta_z(ds):
    require_variables(ds, ("G0",), "x")
    with pytest.raises(AnalysisError, match="the test needs the variables eta0, G_inf"):
        require_variables(ds, ("G0", "eta0", "G_inf"), "the test")
    with pytest.raises(AnalysisError, match="no delta_z"):
        packing_delta_z(ds)
    dz = packing_delta_z(ds.assign_coords(delta_z=(("pressure", "packing"), [[0.1, 0.2]])))
    assert dz.dtype == float and np.array_equal(dz, [[0.1, 0.2]])
