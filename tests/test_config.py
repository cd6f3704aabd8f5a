"""Config validation: every malformed config fails at once, naming file and key."""

import subprocess
import sys
from pathlib import Path

import pytest

from pipeline.config import (
    DELTA_Z_DEFINITIONS,
    PRESSURE_SUBSETS,
    ModesSettings,
    NonaffinitySettings,
    ResponseSettings,
    default_config_path,
    load_config,
    parse_config,
)
from pipeline.errors import ConfigError
from pipeline.modes import MODES_METHODS
from pipeline.response import RESPONSE_METHODS

REPO = Path(__file__).resolve().parent.parent

MINIMAL = '[study]\nname = "t"\n[ensemble]\npressures = [1e-3]\n'


def test_shipped_configs_are_valid():
    quick = load_config(default_config_path())
    paper = load_config(default_config_path().parent / "paper.toml")
    assert quick.name == "quick" and paper.name == "paper"
    # the paper's study: N = 1024, ~8 pressures, ~50 packings, beta = 1, sweep on 20 packings
    assert paper.ensemble.n_particles == 1024
    assert len(paper.ensemble.pressures) == 8
    assert paper.ensemble.packings_per_pressure == 50
    assert paper.response.betas == (1.0,) and not paper.response.prestress
    assert paper.beta_sweep.packings == 20
    positive = [b for b in paper.beta_sweep.betas if b > 0]
    assert min(positive) == 1e-4 and max(positive) == 1e2
    assert 0.0 in paper.beta_sweep.betas  # the exact beta = 0 law (eq. beta0) is checked on the ensemble


def test_default_config_has_one_source():
    # the package's quick.toml is a link to configs/quick.toml, not a copy that could drift
    assert default_config_path() == REPO / "configs" / "quick.toml"
    link = REPO / "pipeline" / "quick.toml"
    assert link.is_symlink() and link.resolve() == default_config_path()


def test_defaults_are_the_papers():
    cfg = parse_config(MINIMAL)
    assert cfg.ensemble.n_particles == 1024
    assert cfg.response.betas == (1.0,)
    assert cfg.response.n_omega == 36 and not cfg.response.prestress
    assert cfg.source == MINIMAL
    assert cfg.response == ResponseSettings() and cfg.modes == ModesSettings()


def test_analysis_variants_and_nonaffinity_defaults():
    cfg = parse_config(MINIMAL)
    assert cfg.nonaffinity is None
    assert cfg.analyses.variants_delta_z == DELTA_Z_DEFINITIONS and cfg.analyses.variants_pressures == PRESSURE_SUBSETS
    assert cfg.analyses.variants_omega_max[0] == 0.3  # the first entry is the main analysis
    cfg = parse_config(MINIMAL + "[nonaffinity]\npackings = 1\n[analyses]\nvariants_s_max = [0.05]\n")
    assert cfg.nonaffinity == NonaffinitySettings(prestress=True, packings=1)
    assert cfg.analyses.variants_s_max == (0.05,)
    # the edges of the model's range are accepted
    assert parse_config(MINIMAL.replace("[1e-3]", "[0.1, 1e-9]")).ensemble.pressures == (0.1, 1e-9)


def test_method_names_are_the_solvers():
    for method in RESPONSE_METHODS:
        assert parse_config(MINIMAL + f'[response]\nmethod = "{method}"\n').response.method == method
    for method in MODES_METHODS:
        count = 0 if method == "dense" else 10
        cfg = parse_config(MINIMAL + f'[modes]\nmethod = "{method}"\ncount = {count}\n')
        assert cfg.modes.method == method


BAD = [
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\nfoo = 1\n", "ensemble.foo", "unknown key"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[respons]\n", "respons", "unknown table"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [-1e-3]\n", "ensemble.pressures", "must be > 0"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = []\n", "ensemble.pressures", "must not be empty"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = \"1e-3\"\n", "ensemble.pressures", "list"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\nn_particles = 12.5\n",
     "ensemble.n_particles", "integer"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\nn_particles = 8\n",
     "ensemble.n_particles", ">= 16"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[response]\nbetas = [-0.5]\n",
     "response.betas", ">= 0"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[response]\nomega_min = 1.0\nomega_max = 0.1\n",
     "response.omega_max", "empty omega range"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[response]\nprestress = 1\n",
     "response.prestress", "true or false"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[response]\nmethod = \"lu\"\n",
     "response.method", "must be one of"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\nn_particles = 16384\n[response]\nmethod = \"spectral\"\n",
     "response.method", "does not fit"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[beta_sweep]\npressure = 1e-2\n",
     "beta_sweep.pressure", "not one of"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [nan]\n", "ensemble.pressures", "finite"),
    ("[study]\n[ensemble]\npressures = [1e-3]\n", "study.name", "required"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[analyses]\nrun = [\"fit\"]\n",
     "analyses.run", "unknown analysis"),
    # the range of the model, a name that is no directory name, analysis variants, [nonaffinity]
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [5.0]\n", "ensemble.pressures",
     "outside 1e-09 <= p <= 0.1"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3, 1e-12]\n", "ensemble.pressures", "small against"),
    ("[study]\nname = \" \"\n[ensemble]\npressures = [1e-3]\n", "study.name", "plain directory name"),
    ("[study]\nname = \"a b\"\n[ensemble]\npressures = [1e-3]\n", "study.name", "plain directory name"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[response]\nbetas = [1e13]\n",
     "response.betas", "round-off"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[beta_sweep]\npressure = 1e-3\nbetas = [1e300]\n",
     "beta_sweep.betas", "exceeds"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[analyses]\nvariants_delta_z = [\"z\"]\n",
     "analyses.variants_delta_z", "unknown name"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[analyses]\nvariants_pressures = [\"all\", \"all\"]\n",
     "analyses.variants_pressures", "repeated"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[analyses]\nvariants_s_max = [0.0]\n",
     "analyses.variants_s_max", "> 0"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[analyses]\nspearman_threshold = 1.0\n",
     "analyses.spearman_threshold", "< 1"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\npackings_per_pressure = 3\n[nonaffinity]\npackings = 4\n",
     "nonaffinity.packings", "exceeds"),
    ("[study]\nname = \"t\"\n[ensemble]\npressures = [1e-3]\n[modes]\nenabled = false\n[nonaffinity]\n",
     "nonaffinity", "needs [modes] enabled"),
]


@pytest.mark.parametrize("text, key, phrase", BAD)
def test_malformed_config_names_key_and_problem(text, key, phrase):
    with pytest.raises(ConfigError) as info:
        parse_config(text, "bad.toml")
    message = str(info.value)
    assert "bad.toml" in message and key in message and phrase in message


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="not valid TOML"):
        parse_config("[study\nname=", "x.toml")
    with pytest.raises(ConfigError, match="no such file"):
        load_config(tmp_path / "absent.toml")


def test_cli_rejects_bad_config_and_writes_nothing(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(BAD[0][0])
    results = tmp_path / "results"
    proc = subprocess.run([sys.executable, "-m", "pipeline", "run", str(bad), "--results", str(results)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "ensemble.foo" in lines[0] and "Traceback" not in proc.stderr
    assert not results.exists()
