r"""The pieces both reports share.

The study report (:mod:`pipeline.report`) and the finite-size report
(:mod:`pipeline.finite_size_report`) share: reading merged datasets, the
digest of their data for the inputs hash, markdown tables, the config's
parameter table and the atomic writing of ``report.md``, ``summary.json`` and
``report_inputs.json``.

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
from pipeline.storage import atomic_path

logger = logging.getLogger(__name__)

__all__ = ["code_files", "dataset_digest", "md_table", "open_merged", "parameter_rows", "write_report_files"]

_HERE = Path(__file__).resolve().parent


def code_files(report_module: str) -> tuple[Path, ...]:
    """The source files whose content enters a report's inputs hash.

    The analyses, the figures, this module, the report module ``report_module`` (its ``__file__``) and
    :mod:`pipeline.response` (the report solves :func:`pipeline.response.no_sliding_viscosity`).
    """
    return tuple(sorted((_HERE / "analysis").glob("*.py"))) + (
        Path(report_module).resolve(), _HERE / "figures.py", Path(__file__).resolve(), _HERE / "response.py")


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
