"""Sphinx configuration of the jamrheo documentation (``sphinx-build -W -n docs docs/_build/html``).

``pip install -e '.[docs]'`` brings everything. The build needs no network: no intersphinx, and
references to other projects' objects are not resolved (``nitpick_ignore_regex``), so ``-n`` checks
every internal reference. The tutorial (``notebooks/analysis.py``, a jupytext percent script) is
converted to a notebook here and executed by myst-nb on the study named by ``JAMRHEO_STUDY``
(CI: the quick study it has just run from the wheel), else ``results/quick`` when it exists,
else the committed reproduction ``results/paper``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(DOCS / "_ext"))
sys.path.insert(0, str(ROOT))

import pipeline  # noqa: E402  (after the path: the docs document this tree's package)

project = "jamrheo"
author = "the jamrheo developers"
copyright = "2026, the jamrheo developers"  # noqa: A001  (Sphinx's name)
release = pipeline.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "numpydoc",
    "myst_nb",
    "jamrheo_docs",
]

exclude_patterns = ["_build", "_ext", "Thumbs.db", ".DS_Store", "**.ipynb_checkpoints"]
html_theme = "furo"
html_title = f"jamrheo {release}"
html_static_path: list[str] = []
templates_path = ["_templates"]

# ------------------------------------------------------------------ the API reference
autosummary_generate = True
autosummary_imported_members = False
autodoc_default_options = {"members": True, "member-order": "bysource", "ignore-module-all": True}
# ignore-module-all: a package page (pipeline, pipeline.analysis) documents its own docstring, not the names
# it re-exports (each is documented in the module that defines it)
autodoc_typehints = "none"  # numpydoc's Parameters sections say the types
numpydoc_show_class_members = False  # autosummary lists them
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks: set[str] = set()

# ------------------------------------------------------------------ references (-n, no network)
nitpicky = True
# other projects' objects (no intersphinx: it would need the network) and typing spellings
nitpick_ignore_regex = [
    (r"py:.*", r"(numpy|np|scipy|xarray|xr|pandas|matplotlib|numba|pyamg|dask|distributed|gsd|ase|netCDF4)"
               r"(\..*)?"),
    (r"py:.*", r"(typing|collections|pathlib|os|io|concurrent|dataclasses|enum|logging|argparse|contextlib)"
               r"(\..*)?"),
    (r"py:.*", r"(int|float|str|bool|dict|list|tuple|set|bytes|object|callable|None|Path|Any|Iterable|"
               r"Iterator|Sequence|Mapping|Callable|ndarray|array_like|array-like|optional|default)"),
    (r"py:.*", r"[A-Z][A-Za-z]*Error|Exception|Warning"),  # builtin exceptions
]
nitpick_ignore_regex.append((r"py:.*", r".*\bpipeline\.errors\.(JamrheoError|JamrheoWarning)\b.*"))
suppress_warnings = ["myst.header"]  # the reports start at their own level-1 heading

# ------------------------------------------------------------------ MyST and the executed tutorial
myst_enable_extensions = ["dollarmath", "colon_fence", "substitution"]
myst_heading_anchors = 3
nb_execution_mode = "force"
nb_execution_timeout = 600
nb_execution_raise_on_error = True  # a failing tutorial fails the build
nb_merge_streams = True


def _skip_foreign(app, what, name, obj, skip, options):
    """Leave out what a module imports from other packages (scipy's cKDTree in pipeline.analysis.contacts)."""
    module = getattr(obj, "__module__", None)
    if what == "module" and isinstance(module, str) and not module.startswith(("pipeline", "kernels")):
        return True
    return None


def setup(app):
    """Sphinx hook of this conf.py."""
    app.connect("autodoc-skip-member", _skip_foreign)


def _tutorial_study() -> Path:
    """The study the tutorial runs on (see the module docstring)."""
    if os.environ.get("JAMRHEO_STUDY"):
        return Path(os.environ["JAMRHEO_STUDY"]).resolve()
    quick = ROOT / "results" / "quick"
    return quick if (quick / "gstar.nc").exists() else ROOT / "results" / "paper"


def _write_if_changed(path: Path, text: str) -> None:
    """Write ``text`` unless ``path`` already holds it (an unchanged source is not rebuilt)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def _write_tutorial() -> None:
    """notebooks/analysis.py -> docs/tutorial.ipynb (not executed: myst-nb executes it)."""
    import jupytext

    notebook = jupytext.read(ROOT / "notebooks" / "analysis.py", fmt="py:percent")
    _write_if_changed(DOCS / "tutorial.ipynb", jupytext.writes(notebook, fmt="ipynb"))


#: the head of the generated API page (the modules' list follows)
_API_HEAD = """# API reference

Generated from the docstrings (numpydoc) of every module of `pipeline/` and `kernels/` (the list is
made from the source tree when the documentation is built, by `docs/conf.py`, so a new module appears
here).

## The public names

`pipeline.__all__`, each under the module that defines it (`pipeline.NAME` imports it on first use):

"""


def _write_api_page() -> None:
    """docs/api.md: the public names and an autosummary of every module of pipeline/ and kernels/.

    ``pipeline.__main__`` runs the CLI on import: left out.
    """
    names = []
    for package in ("pipeline", "kernels"):
        for path in sorted((ROOT / package).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            if "__pycache__" in parts or parts[-1] == "__main__":
                continue
            names.append(".".join(parts[:-1] if parts[-1] == "__init__" else parts))
    public = [f"{getattr(pipeline, n).__module__}.{n}" for n in pipeline.__all__ if n != "__version__"]
    lines = ["```{eval-rst}", ".. autosummary::", "", *(f"   {n}" for n in public), "```", "",
             "## Modules", "", "```{eval-rst}", ".. autosummary::", "   :toctree: api", "",
             *(f"   {n}" for n in names), "```", ""]
    _write_if_changed(DOCS / "api.md", _API_HEAD + "\n".join(lines))


study = _tutorial_study()
os.environ["JAMRHEO_STUDY"] = str(study)  # the kernel inherits the environment
os.environ.setdefault("JAMRHEO_FIGURES", str(DOCS / "_build" / "tutorial_figures"))
os.environ.setdefault("MPLBACKEND", "module://matplotlib_inline.backend_inline")
os.environ.setdefault("OMP_NUM_THREADS", "1")
_write_tutorial()
_write_api_page()
myst_substitutions = {"tutorial_study": str(study)}
