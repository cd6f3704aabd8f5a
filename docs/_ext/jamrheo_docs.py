"""Sphinx directives that generate documentation pages from the code and the committed results.

``.. config-schema::`` writes every key of the study config schema from :mod:`pipeline.config`:
the tables and keys are the settings dataclasses' fields (with their types and defaults), the
descriptions are the comments of the schema block in the module's docstring, and the allowed
names of a choice are read from the validator itself (a config with an unknown name is parsed and
the refusal lists the names it knows). A key documented in the docstring but not in the
dataclasses, or the reverse, is a build warning (an error under ``-W``), so the page cannot drift.

``.. summary-table:: results/paper/summary.json`` writes a committed report's headline numbers;
``.. targets-table::`` the targets of record of ``scale.json``; ``.. benchmark-runs::`` when and how
each benchmark file of record was made.

Warnings that come from the code's docstrings (unresolved references to private helpers or
undocumented constants, numpydoc citations, docutils markup in a docstring) are listed in
``docs/_build/docstring_warnings.txt``. While ``jamrheo_docstring_warning_limit`` (conf.py) is
above 0 they are set aside instead of failing the build, up to that limit; above it the build fails
(a ratchet: the count can only go down). At 0 (the default, when conf.py does not set it) nothing
is set aside: a docstring warning is a warning like any other, an error under ``-W``. The count is
of the documents read in this build: an incremental build re-reads only what changed, so CI builds
afresh (``-E``). Every warning of the hand-written pages fails the build under ``-W``.
"""

from __future__ import annotations

import dataclasses
import json
import logging as logging_module
import re
import types
import typing
from pathlib import Path

from docutils import nodes
from docutils.parsers.rst import Directive
from docutils.statemachine import StringList
from sphinx.util import logging
from sphinx.util.logging import get_node_location

logger = logging.getLogger(__name__)
ROOT = Path(__file__).resolve().parents[2]

#: the smallest valid config, to which one key at a time is added
_BASE = {"study": {"name": '"t"'}, "ensemble": {"pressures": "[1e-3]"},
         "beta_sweep": {"pressure": "1e-3", "packings": "1", "betas": "[1.0]"}}


def schema_comments(doc: str) -> dict[str, dict[str, str]]:
    """``{table: {key: comment}}`` from the ``key = value  # comment`` lines of a docstring's schema block."""
    out: dict[str, dict[str, str]] = {}
    table = key = None
    in_block = False
    for line in doc.splitlines():
        if line.rstrip().endswith("::") and "Schema" in line:
            in_block = True
            continue
        if not in_block:
            continue
        if line and not line.startswith(" "):  # the literal block ends at the first unindented line
            break
        head = re.match(r"^\s{4}\[(\w+)\]\s*(?:#\s*(.*))?$", line)
        item = re.match(r"^\s{4}(\w+)\s*=\s*(.*?)\s*(?:#\s*(.*))?$", line)
        more = re.match(r"^\s{5,}#\s*(.*)$", line)
        if head:
            table, key = head.group(1), None
            out[table] = {"": head.group(2) or ""}
        elif item and table:
            key = item.group(1)
            out[table][key] = item.group(3) or ""
        elif more and table and key:
            out[table][key] = (out[table][key] + " " + more.group(1)).strip()
    return out


def _settings_classes(config_module) -> dict[str, type | None]:
    """``{table: settings dataclass}``; the ``study`` table's keys are fields of StudyConfig itself."""
    hints = typing.get_type_hints(config_module.StudyConfig, vars(config_module))
    classes: dict[str, type | None] = {"study": None}
    for name, hint in hints.items():
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        cls = args[0] if isinstance(hint, types.UnionType) and len(args) == 1 else hint
        if dataclasses.is_dataclass(cls):
            classes[name] = cls
    return classes


def _type_name(hint) -> str:
    text = str(hint).replace("typing.", "")
    return re.sub(r"<class '(\w+)'>", r"\1", text)


def _choices(config_module, table: str, key: str, hint) -> list[str]:
    """The names a string key accepts, from the validator's refusal of an unknown one (else [])."""
    if "str" not in _type_name(hint):
        return []
    bogus = '["__unknown__"]' if "tuple" in _type_name(hint) else '"__unknown__"'
    tables = {t: dict(v) for t, v in _BASE.items() if t != "beta_sweep" or table == "beta_sweep"}
    tables.setdefault(table, {})[key] = bogus
    text = "\n".join(f"[{t}]\n" + "\n".join(f"{k} = {v}" for k, v in kv.items()) for t, kv in tables.items())
    try:
        config_module.parse_config(text, "schema")
    except config_module.ConfigError as exc:
        m = re.search(r"(?:must be one of|known:) ([^()]*?)(?:, got|\))", str(exc))
        return [c.strip() for c in m.group(1).split(",")] if m else []
    return []


def schema_rows(config_module) -> tuple[dict[str, list[tuple[str, str, str, str, str]]], list[str]]:
    """``({table: [(key, type, default, choices, description)]}, problems)`` of the config schema."""
    comments = schema_comments(config_module.__doc__ or "")
    problems = []
    rows: dict[str, list] = {}
    for table, cls in _settings_classes(config_module).items():
        if cls is None:
            hints = typing.get_type_hints(config_module.StudyConfig, vars(config_module))
            fields = {f.name: f for f in dataclasses.fields(config_module.StudyConfig)
                      if f.name in ("name", "description")}
        else:
            hints = typing.get_type_hints(cls, vars(config_module))
            fields = {f.name: f for f in dataclasses.fields(cls)}
        documented = {k for k in comments.get(table, {}) if k}
        for missing in sorted(set(fields) - documented):
            problems.append(f"[{table}] {missing}: a field of the schema without a line in the docstring's schema")
        for extra in sorted(documented - set(fields)):
            problems.append(f"[{table}] {extra}: in the docstring's schema but not a config key")
        out = []
        for key, field in fields.items():
            if field.default is not dataclasses.MISSING:
                default = repr(field.default)
            elif field.default_factory is not dataclasses.MISSING:  # pragma: no cover - none today
                default = repr(field.default_factory())
            else:
                default = "required"
            if table == "ensemble" and key == "pressures" or table == "study" and key == "name":
                default = "required"
            choices = ", ".join(f"`{c}`" for c in _choices(config_module, table, key, hints[key]))
            out.append((key, _type_name(hints[key]), default, choices, comments.get(table, {}).get(key, "")))
        rows[table] = out
    return rows, problems


def _table(headers: list[str], rows: list[list[str]]) -> list[str]:
    """A Markdown pipe table (the pages are MyST: the directives' output is parsed as Markdown)."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(cell or " " for cell in row) + " |" for row in rows]
    return lines


def _literal(text: str) -> str:
    return f"`{text.replace('|', chr(92) + '|')}`" if text else ""


class ConfigSchema(Directive):
    """Every key of the study config schema, from :mod:`pipeline.config`."""

    def run(self):
        """The directive's nodes (docutils API)."""
        import pipeline.config as config_module

        rows, problems = schema_rows(config_module)
        for problem in problems:
            logger.warning("config schema: %s", problem, location=self.state_machine.get_source_and_line())
        comments = schema_comments(config_module.__doc__ or "")
        lines: list[str] = []
        for table, items in rows.items():
            lines += [f"**`[{table}]`**", ""]
            if comments.get(table, {}).get(""):
                first = comments[table][""]
                lines += [first[0].upper() + first[1:] + ".", ""]
            lines += _table(["key", "type", "default", "allowed", "meaning"],
                            [[_literal(k), _literal(t), _literal(d) if d != "required" else "**required**", c,
                              _escape(m)] for k, t, d, c, m in items])
            lines.append("")
        return _parse(self, lines)


def _escape(text: str) -> str:
    """Markdown-safe text in a table cell."""
    return re.sub(r"([*`|_\\<>\[\]])", r"\\\1", text)


def _parse(directive: Directive, lines: list[str]):
    node = nodes.container()
    directive.state.nested_parse(StringList(lines, source="jamrheo_docs"), directive.content_offset, node)
    return node.children


def _estimate(rec) -> str:
    if not isinstance(rec, dict):
        return _escape(str(rec))
    value, error = rec.get("value"), rec.get("error")
    if value is None:
        return "not computed" + (f" ({_escape(rec['reason'])})" if rec.get("reason") else "")
    text = f"{value:.4g}"
    if error is not None:
        text += f" ± {error:.2g}"
    if rec.get("error_systematic") is not None and rec.get("error_statistical") is not None:
        text += f" (stat {rec['error_statistical']:.2g}, syst {rec['error_systematic']:.2g})"
    return text


def _flatten(data: dict, prefix: str = ""):
    """``(key path, text)`` of every estimate (a dict with a ``value``) and every answer in a summary."""
    for name, rec in data.items():
        key = f"{prefix}{name}"
        if not isinstance(rec, dict):
            continue
        if "value" in rec:
            yield key, _estimate(rec)
        elif "answer" in rec and "statement" in rec:
            yield key, f"**{_escape(rec['answer'])}**: {_escape(rec['statement'])}"
        else:
            yield from _flatten(rec, f"{key}.")


class SummaryTable(Directive):
    """The headline numbers of a committed ``summary.json`` (path relative to the repository)."""

    required_arguments = 1

    def run(self):
        """The directive's nodes (docutils API)."""
        path = ROOT / self.arguments[0]
        self.state.document.settings.record_dependencies.add(str(path))
        rows = [[_literal(name), text] for name, text in _flatten(json.loads(path.read_text()))]
        return _parse(self, _table(["summary.json key", "value ± error"], rows))


def _target_value(rec: dict) -> str:
    if "value" in rec:
        return f"{rec['value']:.3g}"
    parts = [f"{rec['value_s']:.3g} s" if "value_s" in rec else "",
             f"{rec['peak_rss_gib']:.3g} GiB" if "peak_rss_gib" in rec else ""]
    return ", ".join(p for p in parts if p)


class TargetsTable(Directive):
    """The ``targets`` of a benchmark file of record (``scale.json``): value, target, met, details."""

    required_arguments = 1

    def run(self):
        """The directive's nodes (docutils API)."""
        path = ROOT / self.arguments[0]
        self.state.document.settings.record_dependencies.add(str(path))
        targets = json.loads(path.read_text())["targets"]
        rows = []
        for name, rec in targets.items():
            details = ", ".join(f"{k} {v}" for k, v in rec.items()
                                if k not in ("value", "value_s", "peak_rss_gib", "target", "met"))
            rows.append([_literal(name), _target_value(rec), _escape(str(rec.get("target", ""))),
                         "yes" if rec.get("met") else "**no**", _escape(details)])
        return _parse(self, _table(["target", "measured", "target value", "met?", "details"], rows))


def _run_info(data: dict) -> tuple[str, str, str]:
    meta = data.get("meta", data)
    git = meta.get("git", {})
    commit = git.get("commit", "") if isinstance(git, dict) else str(git)
    load = meta.get("loadavg_start")
    load = f"{load[0]:.2g}" if isinstance(load, list) and load else ""
    return str(meta.get("date_utc", "")), commit[:10], load


class BenchmarkRuns(Directive):
    """Every ``*.json`` of a benchmark directory: its command, date, commit and load at the start."""

    required_arguments = 1

    def run(self):
        """The directive's nodes (docutils API)."""
        rows = []
        for path in sorted((ROOT / self.arguments[0]).glob("*.json")):
            self.state.document.settings.record_dependencies.add(str(path))
            data = json.loads(path.read_text())
            date, commit, load = _run_info(data)
            command = data.get("meta", data).get("command", "")
            command = " ".join(command) if isinstance(command, list) else str(command)
            rows.append([_literal(path.name), _literal(command), date, _literal(commit), load])
        return _parse(self, _table(["file", "command", "date (UTC)", "commit", "load"], rows))


class _DocstringWarnings(logging_module.Filter):
    """Set aside the warnings located in a docstring (see the module docstring)."""

    def __init__(self):
        super().__init__()
        self.records: list[str] = []
        self.set_aside = False  # True while the limit is above 0 (config-inited)

    def filter(self, record) -> bool:
        if record.levelno < logging_module.WARNING:
            return True
        location = getattr(record, "location", None) or ""
        if isinstance(location, nodes.Node):
            location = get_node_location(location) or ""
        where = f"{location} {record.getMessage()}"
        if "docstring of" in where or "<autosummary>" in where:
            self.records.append(f"{location}: {record.getMessage()}")
            return not self.set_aside
        return True


_FILTER = _DocstringWarnings()


def _set_aside_docstring_warnings(app, config):
    _FILTER.set_aside = config.jamrheo_docstring_warning_limit > 0


def _report_docstring_warnings(app, exception):
    if exception is not None:
        return
    out = Path(app.outdir).parent / "docstring_warnings.txt"
    out.write_text("".join(f"{r}\n" for r in _FILTER.records))
    limit = app.config.jamrheo_docstring_warning_limit
    n = len(_FILTER.records)
    message = f"{n} warnings from docstrings (limit {limit}), listed in {out}"
    if n > limit and _FILTER.set_aside:
        logger.warning("%s: fix the new ones", message)
    else:  # at limit 0 each of them was a warning already
        logger.info(message)


_HREF = re.compile(r'(?:href|src)="([^"#?]+)[^"]*"')


def _check_internal_links(app, exception):
    """Fail the build on a link or image of the HTML output that points to a missing local file.

    Internal links only (no network): every ``href``/``src`` that is not a URL, ``mailto:`` or a
    pure fragment must name a file of the output directory, relative to its page. Cross-references
    are checked by ``-n``; this catches hand-written paths (Markdown links, raw HTML).
    """
    if exception is not None or app.builder.format != "html":
        return
    out = Path(app.outdir)
    broken = []
    for page in sorted(out.rglob("*.html")):
        for target in _HREF.findall(page.read_text(encoding="utf-8", errors="replace")):
            if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("//"):
                continue
            if not (page.parent / target).exists():
                broken.append(f"{page.relative_to(out)}: {target}")
    if broken:
        for b in broken[:20]:
            logger.warning("broken internal link %s", b)
        raise RuntimeError(f"{len(broken)} broken internal links in the HTML output (first: {broken[0]})")


def setup(app):
    """Register the directives and the docstring-warning filter (Sphinx API)."""
    logging_module.getLogger("sphinx").addFilter(_FILTER)
    app.add_config_value("jamrheo_docstring_warning_limit", 0, "env")
    app.connect("config-inited", _set_aside_docstring_warnings)
    app.connect("build-finished", _report_docstring_warnings)
    app.connect("build-finished", _check_internal_links)
    app.add_directive("targets-table", TargetsTable)
    app.add_directive("benchmark-runs", BenchmarkRuns)
    app.add_directive("config-schema", ConfigSchema)
    app.add_directive("summary-table", SummaryTable)
    return {"version": "1", "parallel_read_safe": True}
