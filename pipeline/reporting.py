r"""The pieces both reports share.

The study report (:mod:`pipeline.report`) and the finite-size report
(:mod:`pipeline.finite_size_report`) share one skeleton: the cache (a report
whose inputs hash matches ``report_inputs.json`` is not recomputed,
:func:`up_to_date`), the refusal to replace a fuller report
(:func:`old_summary`, :func:`refuse_less`) and the atomic writing of
``report.md``, ``summary.json`` and ``report_inputs.json``
(:func:`write_report_files`); and its pieces: reading merged datasets, the
digest of their data for the inputs hash, markdown tables, the figures and
the config's parameter table at the end of ``report.md``.

Examples
--------
>>> print(md_table(("a", "b"), [(1, "x|y")]))
| a | b |
|---|---|
| 1 | x\|y |
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import xarray as xr

from pipeline import figures as fg
from pipeline.config import config_to_dict
from pipeline.errors import InputError
from pipeline.storage import atomic_path

logger = logging.getLogger(__name__)

__all__ = ["code_files", "config_block", "dataset_digest", "draw_figure", "figures_and_parameters", "md_table",
           "old_summary", "open_merged", "parameter_rows", "refuse_less", "up_to_date", "write_report_files"]

#: The modules whose code makes the reports' numbers, text and figures, beside the analyses (and the report
#: module itself): their content enters the inputs hash of both reports.
_REPORT_CODE = ("analyses.py", "report_text.py", "finite_size_text.py", "report_figures.py", "figures.py",
                "reporting.py")

_HERE = Path(__file__).resolve().parent


def code_files(report_module: str) -> tuple[Path, ...]:
    """The source files whose content enters a report's inputs hash.

    The analyses, the report module ``report_module`` (its ``__file__``), the table of analyses, the reports'
    text and figures and this module. No solver: a report solves nothing (the beta -> infinity limit of
    eta_inf is a result of the study, read from ``gstar.nc``), so a solver's code is not an input of it.
    """
    return tuple(sorted((_HERE / "analysis").glob("*.py"))) + (Path(report_module).resolve(),) + tuple(
        _HERE / name for name in _REPORT_CODE)


def open_merged(path):
    """A merged dataset loaded into memory, or None if ``path`` does not exist."""
    path = Path(path)
    if not path.exists():
        return None
    with xr.open_dataset(path, engine="netcdf4") as ds:
        return ds.load()


def dataset_digest(ds, h) -> None:
    """Feed the data of ``ds`` (variables and coordinates, not the attributes) into the hash ``h``."""
    for name in sorted(map(str, ds.variables)):
        v = ds[name]
        h.update(name.encode())
        h.update(str(v.dims).encode())
        values = np.ascontiguousarray(v.values)
        h.update(values.tobytes() if values.dtype.kind != "O" else repr(values.tolist()).encode())


def draw_figure(out: list, fig_dir: Path, fname: str, title: str, draw, caption) -> None:
    """Draw one report figure to ``fig_dir / fname`` and list it in ``out`` as (file name, title, caption).

    ``draw()`` returns the figure (or an axes of it); ``caption`` is a string or a callable giving one
    after the drawing. A figure that cannot be drawn is listed as (None, title, "Not drawn: <reason>")
    and logged: a report never fails on a figure.
    """
    try:
        fg.save_figure(draw(), fig_dir / fname)
        out.append((fname, title, caption() if callable(caption) else caption))
    except Exception as exc:  # noqa: BLE001 - a figure that cannot be drawn is reported, not fatal
        logger.warning("figure %s not drawn: %s", fname, exc)
        out.append((None, title, f"Not drawn: {type(exc).__name__}: {exc}"))


def md_table(header, rows) -> str:
    """A markdown table; ``|`` and newlines in the cells are escaped."""
    def clean(x):
        return str(x).replace("|", "\\|").replace("\n", " ")
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(clean(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def parameter_rows(config) -> list[tuple]:
    """``(key, value)`` rows of every config setting but the study's name, description and source."""
    rows = []
    for section, values in config_to_dict(config).items():
        if section in ("source", "path", "name", "description"):
            continue
        if isinstance(values, dict):
            for k, v in values.items():
                rows.append((f"{section}.{k}", ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v)
                             if isinstance(v, (list, tuple)) else v))
        else:
            rows.append((section, "none" if values is None else values))
    return rows


def write_report_files(root, summary: dict, lines: list[str], *, digest: str, figures, seconds: float) -> Path:
    """Write ``summary.json``, ``report.md`` and the cache ``report_inputs.json`` into ``root``, each atomically.

    ``figures`` are ``(file name or None, ...)`` tuples; ``seconds`` the time of the analyses and figures.
    Returns the path of ``report.md``.
    """
    root = Path(root)
    summary_path, report_path = root / "summary.json", root / "report.md"
    with atomic_path(summary_path) as tmp:
        tmp.write_text(json.dumps(summary, indent=1, allow_nan=False) + "\n")
    with atomic_path(report_path) as tmp:
        tmp.write_text("\n".join(lines))
    # the cache holds only what the inputs determine (no time): re-analysing unchanged inputs changes no byte
    # of summary.json or report_inputs.json (issue 20); the times are in report.md's provenance
    with atomic_path(root / "report_inputs.json") as tmp:
        tmp.write_text(json.dumps({"hash": digest, "figures": [f[0] for f in figures if f[0]]}, indent=1) + "\n")
    logger.info("wrote %s, %s and %d figures (%.1f s)", report_path, summary_path,
                sum(1 for f in figures if f[0]), seconds)
    return report_path


def up_to_date(root, digest: str) -> Path | None:
    """``report.md`` of ``root`` when ``report_inputs.json`` holds ``digest`` and every file it lists exists, else None.

    The cache of both reports: a report of unchanged inputs is returned, not recomputed.
    """
    root = Path(root)
    cache_path, report_path = root / "report_inputs.json", root / "report.md"
    if not (cache_path.exists() and report_path.exists() and (root / "summary.json").exists()):
        return None
    try:
        cached = json.loads(cache_path.read_text())
    except (OSError, ValueError):
        cached = {}
    if cached.get("hash") == digest and all((root / "figures" / f).exists() for f in cached.get("figures", [])):
        logger.info("report of %s is up to date (inputs unchanged, %s): not recomputed", root, digest[:12])
        return report_path
    return None


def old_summary(root) -> dict:
    """The ``summary.json`` of an existing report in ``root`` ({} without one, or if it cannot be read)."""
    path = Path(root) / "summary.json"
    if not path.exists():
        return {}
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def refuse_less(root, lost, why: str = "") -> None:
    """Raise :class:`~pipeline.errors.InputError` if ``lost``: names the existing report has, the new one not."""
    if not lost:
        return
    raise InputError(f"refusing to replace {Path(root) / 'report.md'} with a report that has less: "
                     + (f"{why}; " if why else "")
                     + f"{len(lost)} of its numbers would be lost ({', '.join(lost[:6])}"
                     f"{', ...' if len(lost) > 6 else ''}). Restore the missing data, or move the old report "
                     "away, or force it (--force) to write a partial one")


def figures_and_parameters(figures, config) -> list[str]:
    """Markdown: the ``## Figures`` (``(file name or None, title, caption)``) and ``## Study parameters`` sections."""
    md = ["## Figures", ""]
    for fname, title, caption in figures:
        md += [f"### {title}", ""] + ([f"![{title}](figures/{fname})", ""] if fname else []) + [caption, ""]
    return md + ["## Study parameters", "", md_table(("parameter", "value"), parameter_rows(config)), ""]


def config_block(config) -> list[str]:
    """Markdown: the config file that made the report, verbatim (the end of ``report.md``)."""
    return ["", "Config:", "", "```toml", config.source.rstrip(), "```", ""]
