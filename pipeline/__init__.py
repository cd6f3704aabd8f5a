"""jamrheo: linear viscoelastic response of jammed soft-disk packings.

Everything that is not a Numba kernel lives here: packings and their files,
stiffness and damping matrices, the response solvers, configs, orchestration,
storage, analysis and the command line (``python -m pipeline`` or ``jamrheo``).

The public Python API is listed in ``__all__``; each name is imported from its
module on first use, so ``import pipeline`` (and the command line) stays fast.

Examples
--------
From a packing to G*(omega) and the relaxational modes (eqs. osc_eom and
geneigprob of the paper):

>>> import numpy as np
>>> import pipeline
>>> p = pipeline.make_packing(64, 1e-2, seed=1)
>>> system = pipeline.linear_system(p, beta=1.0)
>>> g = pipeline.complex_shear_modulus(system, np.logspace(-4, 1, 6))
>>> bool(np.all(g.residual < 1e-8))
True
>>> modes = pipeline.relaxational_modes(system)
>>> bool(np.all(np.diff(modes.eigenrate) >= 0))
True
"""

from importlib import import_module

#: public name -> module that defines it (one way to reach each)
_API = {
    # packings (pipeline.packing, pipeline.jamming, pipeline.packing_io)
    "Packing": "pipeline.packing",
    "describe_packing": "pipeline.packing",
    "make_packing": "pipeline.jamming",
    "read_packing": "pipeline.packing_io",
    "write_packing": "pipeline.packing_io",
    # matrices and response (pipeline.matrices, pipeline.response, pipeline.modes)
    "LinearSystem": "pipeline.matrices",
    "linear_system": "pipeline.matrices",
    "complex_shear_modulus": "pipeline.response",
    "frequency_grid": "pipeline.response",
    "quasistatic_limits": "pipeline.response",
    "high_frequency_limits": "pipeline.response",
    "relaxational_modes": "pipeline.modes",
    "Modes": "pipeline.modes",
    # datasets, studies and reports
    "response_dataset": "pipeline.datasets",
    "modes_dataset": "pipeline.datasets",
    "StudyConfig": "pipeline.config",
    "load_config": "pipeline.config",
    "default_config_path": "pipeline.config",
    "run_study": "pipeline.study",
    "task_status": "pipeline.study",
    "study_dir": "pipeline.tasks",
    "write_report": "pipeline.report",
}

__all__ = sorted(_API) + ["__version__"]


def __getattr__(name):
    """Import a public name from its module on first use (PEP 562)."""
    if name == "__version__":  # importlib.metadata costs ~40 ms: only when asked for
        from pipeline.version import version  # release or development build: pipeline.version.describe()

        value = version()
        globals()[name] = value
        return value
    try:
        module = _API[name]
    except KeyError:
        raise AttributeError(f"module 'pipeline' has no attribute {name!r}") from None
    value = getattr(import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_API))
