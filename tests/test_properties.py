"""Property-based tests (hypothesis): packing file round trips and config validation.

* Any valid packing written as netCDF or text reads back bit for bit (the
  text format prints 17 significant digits, enough for every float64).
* Any config drawn from the documented ranges parses to the values written;
  a value made invalid in one key is refused with a ConfigError naming that key.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.config import parse_config
from pipeline.errors import ConfigError
from pipeline.packing import Packing
from pipeline.packing_io import read_packing, write_packing

FAST = settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
FINITE = dict(allow_nan=False, allow_infinity=False)


@st.composite
def packings(draw):
    n = draw(st.integers(min_value=2, max_value=12))
    box = draw(st.floats(min_value=1.0, max_value=1e3, **FINITE))
    xy = st.floats(min_value=0.0, max_value=box, exclude_max=True, **FINITE)
    position = np.array(draw(st.lists(st.tuples(xy, xy), min_size=n, max_size=n)), float)
    radius = np.array(draw(st.lists(st.floats(min_value=1e-3, max_value=box / 8, **FINITE), min_size=n, max_size=n)))
    pressure = draw(st.none() | st.floats(min_value=1e-9, max_value=0.5, **FINITE))
    seed = draw(st.none() | st.integers(min_value=0, max_value=2**31 - 1))
    return Packing(position=position, radius=radius, box_length=box, pressure=pressure, seed=seed)


@FAST
@given(packing=packings(), suffix=st.sampled_from([".nc", ".txt"]))
def test_packing_files_round_trip_bit_for_bit(tmp_path, packing, suffix):
    path = tmp_path / f"p{suffix}"
    write_packing(packing, path)
    back = read_packing(path)
    np.testing.assert_array_equal(back.position, packing.position)
    np.testing.assert_array_equal(back.radius, packing.radius)
    assert back.box_length == packing.box_length
    assert back.pressure == packing.pressure and back.seed == packing.seed


BASE = '[study]\nname = "prop"\n'


@st.composite
def valid_configs(draw):
    n = draw(st.integers(min_value=16, max_value=4096))
    pressures = draw(st.lists(st.floats(min_value=1e-8, max_value=0.05, **FINITE), min_size=1, max_size=4, unique=True))
    betas = draw(st.lists(st.floats(min_value=0.0, max_value=1e3, **FINITE), min_size=1, max_size=3, unique=True))
    lo = draw(st.floats(min_value=1e-8, max_value=1.0, **FINITE))
    hi = lo * draw(st.floats(min_value=2.0, max_value=1e6, **FINITE))
    n_omega = draw(st.integers(min_value=2, max_value=64))
    packings = draw(st.integers(min_value=1, max_value=100))
    text = (BASE + f"[ensemble]\nn_particles = {n}\npressures = {[float(p) for p in pressures]!r}\n"
            f"packings_per_pressure = {packings}\n"
            f"[response]\nbetas = {[float(b) for b in betas]!r}\nomega_min = {lo!r}\nomega_max = {hi!r}\n"
            f"n_omega = {n_omega}\n")
    return text, dict(n=n, pressures=pressures, betas=betas, lo=lo, hi=hi, n_omega=n_omega, packings=packings)


@FAST
@given(valid_configs())
def test_valid_configs_parse_to_the_values_written(drawn):
    text, v = drawn
    cfg = parse_config(text, "prop.toml")
    assert cfg.ensemble.n_particles == v["n"] and cfg.ensemble.packings_per_pressure == v["packings"]
    assert sorted(cfg.ensemble.pressures) == sorted(v["pressures"])
    assert sorted(cfg.response.betas) == sorted(v["betas"])
    assert (cfg.response.omega_min, cfg.response.omega_max, cfg.response.n_omega) == (v["lo"], v["hi"], v["n_omega"])


#: One key made invalid, the key the message must name, and a strategy for the bad value.
INVALID = {
    "ensemble.n_particles": st.integers(max_value=15) | st.floats(min_value=16.5, max_value=1e4, **FINITE)
    | st.just('"many"'),
    "ensemble.pressures": st.floats(max_value=0.0, **FINITE).map(lambda p: [p]) | st.just([]) | st.just('"high"'),
    "ensemble.packings_per_pressure": st.integers(max_value=0),
    "response.betas": st.floats(max_value=-1e-12, **FINITE).map(lambda b: [b]),
    "response.n_omega": st.integers(max_value=0),
    "response.method": st.sampled_from(['"lu"', '"exact"', "3"]),
}


def _render(value):
    if isinstance(value, list):
        return "[" + ", ".join(repr(float(x)) for x in value) + "]"
    return value if isinstance(value, str) else repr(value)


@FAST
@given(key=st.sampled_from(sorted(INVALID)), data=st.data())
def test_one_invalid_key_is_refused_by_name(key, data):
    table, name = key.split(".")
    value = _render(data.draw(INVALID[key]))
    tables = {"ensemble": {"pressures": "[1e-3]"}, "response": {}}
    tables[table][name] = value
    text = BASE + "".join(f"[{t}]\n" + "".join(f"{k} = {v}\n" for k, v in kv.items()) for t, kv in tables.items())
    with pytest.raises(ConfigError, match=f"key '{key}'"):
        parse_config(text, "prop.toml")
