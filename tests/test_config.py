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


@pytest.mark.slow  # CLI subprocesses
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


# ----------------------------------------------------------------------------- several sizes
SIZES = '[study]\nname = "fs"\n[ensemble]\npressures = [1e-3]\nn_particles = [64, 256, 1024]\n'

BAD_SIZES = [
    ("n_particles = [64, 256, 1024]", "n_particles = []", "ensemble.n_particles", "must not be empty"),
    ("n_particles = [64, 256, 1024]", "n_particles = [256, 64]", "ensemble.n_particles", "distinct and ascending"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64, 64]", "ensemble.n_particles", "distinct and ascending"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64, 8]", "ensemble.n_particles", ">= 16"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64, 100.5]", "ensemble.n_particles", "integer"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64, 256, 1024]\npackings_per_pressure = [4, 2]",
     "ensemble.packings_per_pressure", "one count per size"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64, 256, 1024]\npackings_per_pressure = [4, 0, 1]",
     "ensemble.packings_per_pressure", ">= 1"),
    ("n_particles = [64, 256, 1024]", "n_particles = 64\npackings_per_pressure = [4]",
     "ensemble.packings_per_pressure", "needs a list of sizes"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64, 256, 1024]\npackings_per_pressure = [4, 3, 2]\n"
     "[nonaffinity]\npackings = 3", "nonaffinity.packings", "exceeds"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64, 256, 16384]\n[modes]\nmethod = \"dense\"\n"
     "[nonaffinity]\npackings = 1", "nonaffinity", "above modes.dense_limit"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64, 256, 16384]\n[analyses]\nrun = [\"collapse\"]",
     "modes.method", "does not fit"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64, 16384]\n[response]\nmethod = \"spectral\"",
     "response.method", "does not fit"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64]\n[modes]\ndense_limit = 100000",
     "modes.dense_limit", "exceeds"),
    ("n_particles = [64, 256, 1024]", "n_particles = [64]\n[dos]\nmethod = \"kpm\"", "dos.method", "must be one of"),
]


@pytest.mark.parametrize("old, new, key, phrase", BAD_SIZES)
def test_malformed_sizes_name_key_and_problem(old, new, key, phrase):
    with pytest.raises(ConfigError) as info:
        parse_config(SIZES.replace(old, new), "bad.toml")
    message = str(info.value)
    assert "bad.toml" in message and f"key '{key}'" in message and phrase in message
    assert "\n" not in message


def test_several_sizes_and_their_studies(tmp_path):
    from pipeline.config import plans_dos, plans_modes, size_config, size_packings, study_sizes
    from pipeline.tasks import study_dir

    cfg = parse_config(SIZES + "packings_per_pressure = [8, 4, 2]\n", "fs.toml")
    assert study_sizes(cfg) == (64, 256, 1024)
    assert [size_packings(cfg, n) for n in study_sizes(cfg)] == [8, 4, 2]
    for n, count in zip((64, 256, 1024), (8, 4, 2)):
        sub = size_config(cfg, n)
        assert sub.name == f"fs/N{n}" and study_sizes(sub) == (n,)
        assert sub.ensemble.n_particles == n and sub.ensemble.packings_per_pressure == count
        assert study_dir(sub, tmp_path) == tmp_path / "fs" / f"N{n}"
        # everything else is the study's
        assert (sub.response, sub.modes, sub.dos, sub.analyses, sub.source) == \
            (cfg.response, cfg.modes, cfg.dos, cfg.analyses, cfg.source)
        assert sub.ensemble.pressures == cfg.ensemble.pressures and sub.ensemble.seed == cfg.ensemble.seed
        assert plans_modes(sub) and not plans_dos(sub)
    # one count for every size
    one = parse_config(SIZES + "packings_per_pressure = 5\n")
    assert [size_config(one, n).ensemble.packings_per_pressure for n in study_sizes(one)] == [5, 5, 5]
    with pytest.raises(ConfigError, match="key 'ensemble.n_particles': 512 is not one of the sizes"):
        size_config(one, 512)
    with pytest.raises(ValueError, match="single-size config"):
        plans_modes(one)
    # a single int keeps the one-size layout: size_config is the config itself
    single = parse_config(MINIMAL)
    assert study_sizes(single) == (1024,) and size_config(single, 1024) is single


def test_sizes_above_the_dense_limit_get_dos_tasks():
    from pipeline.config import plans_dos, plans_modes, size_config

    cfg = parse_config(SIZES.replace("[64, 256, 1024]", "[64, 256, 16384]"))
    assert [(plans_modes(size_config(cfg, n)), plans_dos(size_config(cfg, n))) for n in (64, 256, 16384)] == \
        [(True, False), (True, False), (False, True)]
    low = parse_config(SIZES + "[modes]\ndense_limit = 100\n")  # a lower limit of one's own
    assert [plans_modes(size_config(low, n)) for n in (64, 256, 1024)] == [True, False, False]
    off = parse_config(SIZES + "[modes]\nenabled = false\n")
    assert [plans_dos(size_config(off, n)) for n in (64, 256, 1024)] == [True, True, True]
    assert parse_config(MINIMAL).dos.method == "auto"


def test_dos_methods_are_the_dos_tasks():
    from pipeline.config import DOS_METHODS
    from pipeline.dos import DOS_METHODS as COUNTERS

    assert DOS_METHODS == ("auto", *COUNTERS)
    for method in DOS_METHODS:
        assert parse_config(MINIMAL + f'[dos]\nmethod = "{method}"\n').dos.method == method


def test_finite_size_config_is_valid():
    from pipeline.config import study_sizes

    cfg = load_config(REPO / "configs" / "finite_size.toml")
    assert study_sizes(cfg) == (256, 1024, 4096, 16384)
    assert cfg.response.betas == (1.0,) and cfg.response.n_omega == 36 and not cfg.modes.enabled
    paper = load_config(REPO / "configs" / "paper.toml")
    for name in ("variants_omega_max", "variants_s_max", "variants_delta_z", "variants_pressures"):
        assert getattr(cfg.analyses, name) == getattr(paper.analyses, name)  # the honest errors of issue 12
    counts = cfg.ensemble.packings_per_pressure
    assert list(counts) == sorted(counts, reverse=True) and min(counts) >= 2  # fewer at large N, errors at all
    # p N^2 from order 1 (the lowest pressure at the smallest size) to >> 1
    p = sorted(cfg.ensemble.pressures)
    assert p[0] * 256**2 < 3 and p[-1] * 256**2 > 100


def test_slq_settings_of_the_dos_table():
    from pipeline.dos import SLQ_PROBES, SLQ_STEPS

    default = parse_config(MINIMAL).dos
    assert (default.n_probe, default.lanczos_steps) == (SLQ_PROBES, SLQ_STEPS)
    cfg = parse_config(MINIMAL + '[dos]\nmethod = "slq"\nn_probe = 8\nlanczos_steps = 40\n')
    assert (cfg.dos.n_probe, cfg.dos.lanczos_steps) == (8, 40)
    for bad, phrase in (("n_probe = 1", "dos.n_probe"), ("lanczos_steps = 3", "dos.lanczos_steps"),
                        ("n_probe = 2.5", "must be an integer")):
        with pytest.raises(ConfigError, match=phrase):
            parse_config(MINIMAL + f'[dos]\nmethod = "slq"\n{bad}\n')
    with pytest.raises(ConfigError, match=r"dos.n_probe.*needs method = \"slq\" \(not 'slicing'\)"):
        parse_config(MINIMAL + '[dos]\nmethod = "slicing"\nn_probe = 8\n')


def test_every_registry_matches_the_one_list_of_names():
    """pipeline.names holds every closed list; each registry that implements one has exactly its names."""
    import numpy as np

    import pipeline.config as config
    from pipeline import names
    from pipeline.analyses import run_order
    from pipeline.analysis.selection import pressure_subset
    from pipeline.cli import build_parser
    from pipeline.dos import DOS_METHODS as COUNTERS
    from pipeline.jamming import DISTRIBUTIONS
    from pipeline.modes import DENSE_MAX_PARTICLES, dense_size_limit
    from pipeline.modes_methods import METHODS as EIGENSOLVERS
    from pipeline.response import RESPONSE_METHODS as RESPONSE
    from pipeline.response_methods import METHODS as SOLVERS
    from pipeline.tasks import KINDS

    assert tuple(SOLVERS) == names.RESPONSE_SOLVERS and RESPONSE == names.RESPONSE_METHODS
    assert tuple(EIGENSOLVERS) == names.MODES_METHODS == MODES_METHODS
    assert tuple(COUNTERS) == names.DOS_COUNTERS and names.DOS_METHODS == ("auto", *COUNTERS)
    assert DISTRIBUTIONS == names.DISTRIBUTIONS and KINDS == names.TASK_KINDS
    assert tuple(dict.fromkeys(spec.switch for spec in run_order())) == names.ANALYSES
    assert DENSE_MAX_PARTICLES == dense_size_limit() == names.DENSE_MAX_PARTICLES
    pressures = np.array([1e-2, 1e-3, 1e-4, 1e-5, 1e-6])
    for name in names.PRESSURE_SUBSETS:
        assert pressure_subset(pressures, name).any()
    # the config and the CLI read the lists, not copies
    for name in ("ANALYSES", "DELTA_Z_DEFINITIONS", "PRESSURE_SUBSETS", "DOS_METHODS", "MODES_METHODS",
                 "RESPONSE_METHODS", "DISTRIBUTIONS", "FAILURE_POLICIES"):
        assert getattr(config, name) is getattr(names, name), name
    parser = build_parser("jamrheo")
    sub = next(a for a in parser._actions if a.dest == "command").choices
    for command, option, expected in (("pack", "--distribution", names.DISTRIBUTIONS),
                                      ("response", "--method", names.RESPONSE_METHODS),
                                      ("response", "--on-failure", names.FAILURE_POLICIES),
                                      ("modes", "--method", names.MODES_METHODS),
                                      ("dos", "--method", names.DOS_METHODS)):
        action = next(a for a in sub[command]._actions if option in a.option_strings)
        assert tuple(action.choices) == expected, (command, option)


def test_parsing_a_config_imports_no_eigensolver_or_g_star_method():
    code = ("import sys, pipeline.config as c; c.load_config(c.default_config_path()); "
            "print(sorted(m for m in ('pipeline.modes', 'pipeline.response', 'pipeline.response_methods', "
            "'pipeline.modes_methods', 'pipeline.dos', 'pyamg') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == "[]", out.stdout


# ----------------------------------------------------------------------------- the contact law (issue 26)
def test_contact_exponent_defaults_to_harmonic_and_accepts_hertz():
    assert parse_config(MINIMAL).ensemble.contact_exponent == 2.0
    assert parse_config(MINIMAL + "contact_exponent = 2\n").ensemble.contact_exponent == 2.0
    assert parse_config(MINIMAL + "contact_exponent = 2.5\n").ensemble.contact_exponent == 2.5
    import pipeline.config as config

    assert "contact_exponent = 2.0" in config.__doc__  # documented in the schema block


@pytest.mark.parametrize("bad", ["5", "1", "0.5", "-2.5", "true", '"2.5"', "[2.5]", "inf", "nan"])
def test_contact_exponent_outside_one_to_four_is_refused_in_one_line(bad):
    with pytest.raises(ConfigError) as err:
        parse_config(MINIMAL + f"contact_exponent = {bad}\n", "hertz.toml")
    message = str(err.value)
    assert "\n" not in message
    assert message.startswith("config hertz.toml: key 'ensemble.contact_exponent': contact_exponent must be a "
                              "number in (1, 4]"), message


def test_the_default_protocol_follows_the_dimension(tmp_path):
    """No [ensemble] protocol: "ladder" for disks, "ladder-stable" for spheres; a given one is kept."""
    from pipeline.config import load_config

    base = '[study]\nname = "x"\n[ensemble]\nn_particles = 64\npressures = [1e-2]\npackings_per_pressure = 1\n'
    for extra, want in (("", "ladder"), ("dim = 3\n", "ladder-stable"), ('dim = 3\nprotocol = "ladder"\n', "ladder")):
        path = tmp_path / "c.toml"
        path.write_text(base + extra)
        assert load_config(path).ensemble.protocol == want
