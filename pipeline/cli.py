"""The jamrheo command line: ``python -m pipeline SUBCOMMAND ...`` or ``jamrheo SUBCOMMAND ...``.

Only this module configures logging handlers and progress bars. Every
:class:`~pipeline.errors.JamrheoError` (and every argument error) ends the
program with a single line on stderr and a non-zero exit status. The
library is imported inside the subcommands, so that ``--help`` and argument
errors answer at once, and each subcommand imports only what it uses.

Before computing anything, a subcommand checks what could make it fail
late or lose data: an output path that is one of the inputs, a directory,
or not writable (:func:`check_output`); a request larger than the memory
available (:mod:`pipeline.resources`); a packing out of force balance
(``response``, ``modes``: refused unless ``--allow-unbalanced``, which is
recorded in the output's attributes); an unreachable ``--scheduler``; a
study that was never run or whose merged datasets are corrupt (``report``).
Negative numbers are accepted as option values (``--pressure -1e-3``), so
that the physics check, not the argument parser, answers.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import math
import os
import re
import sys
import time
import warnings
from pathlib import Path

from pipeline import names
from pipeline.errors import InputError, JamrheoError, JamrheoWarning

logger = logging.getLogger(__name__)


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are a single line (no usage dump)."""

    def error(self, message):
        """Exit with status 2 and the one line ``PROG: error: MESSAGE`` (argparse API)."""
        self.exit(2, f"{self.prog}: error: {message}\n")


class _VersionAction(argparse.Action):
    """``--version``: print :func:`pipeline.version.describe` and exit (asked only when given: git runs)."""

    def __init__(self, option_strings, dest, **kwargs):
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None):
        from pipeline.version import describe

        print(describe())  # on stdout, as argparse's own version action
        parser.exit(0)


def _number(kind, minimum, strict):
    """Argparse type: a finite ``kind`` (float or int) that is > (strict) or >= ``minimum``.

    Integers may be written as integral floats (``1e6``).
    """
    noun = "an integer" if kind is int else "a number"

    def parse(text: str):
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {noun}: {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
        if kind is int:
            try:
                value = int(text)
            except ValueError:
                if not value.is_integer():
                    raise argparse.ArgumentTypeError(f"not {noun}: {text!r}") from None
                value = int(value)
        if minimum is not None and (value <= minimum if strict else value < minimum):
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {minimum}, got {text}")
        return value

    return parse


_positive_float = _number(float, 0, strict=True)
_nonnegative_float = _number(float, 0, strict=False)
_finite_float = _number(float, None, strict=False)
_positive_int = _number(int, 0, strict=True)
_nonnegative_int = _number(int, 0, strict=False)
#: The smallest N ``pack`` accepts (below it the minimum image convention fails for bidisperse disks).
MIN_PARTICLES = 16
_particle_count = _number(int, MIN_PARTICLES, strict=False)
#: The dimensions ``pack --dim`` takes (:data:`pipeline.dimension.SUPPORTED_DIMENSIONS`, written here so
#: that building the parser imports no numpy; a test keeps the two equal).
DIMENSIONS = (2, 3)
#: What the particles of a packing of each dimension are called in messages.
_PARTICLES = {2: "disks", 3: "spheres"}
_NEGATIVE_NUMBER = re.compile(r"-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|-inf(inity)?|-nan", re.IGNORECASE)


def _join_negative_values(argv: list[str]) -> list[str]:
    """``["--pressure", "-1e-3"]`` -> ``["--pressure=-1e-3"]``, which argparse reads as a value.

    argparse takes ``-1e-3`` for an option (it knows only ``-1`` and ``-.5``
    as negative numbers), so the physics check would never see it.
    """
    out: list[str] = []
    for arg in argv:
        if (out and _NEGATIVE_NUMBER.fullmatch(arg) and out[-1].startswith("--") and "=" not in out[-1]
                and out[-1] != "--"):
            out[-1] = f"{out[-1]}={arg}"
        else:
            out.append(arg)
    return out


# --------------------------------------------------------------------------- checks
def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def check_output(out, *inputs) -> Path:
    """Refuse an output path that would lose data or fail only after the computation.

    Refused, with one line: ``out`` is one of ``inputs`` (the same file, also
    through a link), an existing directory, or in a directory that cannot be
    written. A missing directory is created when the output is written.

    Raises
    ------
    InputError
    """
    out = Path(out)
    for source in inputs:
        if _same_file(out, Path(source)):
            raise InputError(f"--out {out} is the input file {source}: refusing to overwrite an input "
                             "(give another output name)")
    if out.is_dir():
        raise InputError(f"--out {out} is a directory: give a file name")
    parent = out.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"--out {out}: {parent} is not a directory")
    try:  # the way the output will be written: a new file in that directory, renamed
        import tempfile

        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as exc:
        raise InputError(f"--out {out}: cannot write in {parent} ({exc.strerror or exc})") from None
    return out


def _check_beta(beta: float) -> None:
    from pipeline.config import MAX_BETA

    if beta > MAX_BETA:
        raise InputError(f"--beta {beta:g} exceeds {MAX_BETA:g}: beyond it b_par is below the round-off "
                         "of b_perp in the damping matrix")


def _balanced_packing(path, allow_unbalanced: bool):
    """Read a packing for response/modes; refuse it out of force balance unless allowed.

    Returns the packing and the attributes that record the check.
    """
    from pipeline.packing import FORCE_BALANCE_TOLERANCE, check_force_balance, describe_packing
    from pipeline.packing_io import read_packing

    packing = read_packing(path)
    if allow_unbalanced:
        try:
            residual = describe_packing(packing)["residual"]
        except InputError as exc:
            raise InputError(f"{path}: {exc}") from None
        logger.warning("%s: force residual %.3g, not checked (--allow-unbalanced)", path, residual)
    else:
        residual = check_force_balance(packing, where=str(path))
    return packing, {"allow_unbalanced": int(allow_unbalanced), "packing_residual": float(residual),
                     "force_balance_tolerance": FORCE_BALANCE_TOLERANCE}


# --------------------------------------------------------------------------- handlers
def _cmd_pack(args) -> int:
    from pipeline.packing import check_contact_exponent, check_model_pressure
    from pipeline.resources import check_memory, packing_memory

    check_output(args.out)
    check_model_pressure(args.pressure)
    if args.contact_exponent is not None:
        check_contact_exponent(args.contact_exponent)  # one line, before any work
    check_memory(packing_memory(args.n, dim=args.dim), f"a packing of {args.n} {_PARTICLES[args.dim]}")

    from pipeline.jamming import make_packing
    from pipeline.jamming_checkpoint import checkpoint_path
    from pipeline.packing import describe_packing
    from pipeline.packing_io import write_packing

    # a packing that takes longer than a minute can be stopped and resumed by the same command
    resume = checkpoint_path(args.out)
    kwargs = dict(seed=args.seed, distribution=args.distribution, polydispersity=args.polydispersity,
                  checkpoint=resume)
    if args.dim != 2:
        kwargs["dim"] = args.dim  # d = 2 calls make_packing as before
    if args.protocol is not None:
        kwargs["protocol"] = args.protocol  # make_packing refuses an unknown name in one line
    if args.contact_exponent is not None:
        kwargs["contact_exponent"] = args.contact_exponent
    with _PackingProgress(args.n, args.pressure) as progress:
        if progress.wanted:
            kwargs["progress"] = progress
        packing = make_packing(args.n, args.pressure, **kwargs)
    write_packing(packing, args.out)
    resume.unlink(missing_ok=True)  # only once the packing is stored
    _print_description(_description(packing, describe_packing(packing)), args.out)
    return 0


class _PackingProgress:
    """Progress of ``make_packing``: ``progress(stage, step, residual, pressure)`` shown on stderr.

    A tqdm status line when stderr is a terminal, else one line every
    :attr:`EVERY` seconds: the stage, the force residual, the pressure
    against its target (the ``decompress`` stage walks a ladder of pressures
    down to it), the elapsed time and, from the FIRE step rate and the step
    budget (2000 N + 200000), an upper bound of the time left.
    Only for N >= :attr:`MIN_N` (smaller packings take seconds).
    """

    MIN_N = 4096
    EVERY = 10.0

    def __init__(self, n: int, target: float):
        self.n = n
        self.target = target
        self.budget = 2000 * n + 200_000
        self.wanted = n >= self.MIN_N
        self.bar = None
        self.fire_steps = 0
        self.start = self.last = time.perf_counter()

    def __enter__(self):
        if self.wanted and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=self.budget, desc="packing", unit="step", file=sys.stderr, dynamic_ncols=True,
                            bar_format="{desc}: {n_fmt} FIRE steps [{elapsed}] {postfix}")
        return self

    def line(self, stage, step, residual, pressure, now) -> str:
        """``packing N=...: STAGE, residual R, p P, S FIRE steps in T s, at most M min left``.

        ``step`` counts FIRE steps, except in the ``newton`` stage, where it is the iteration.
        """
        if stage != "newton":
            self.fire_steps = int(step)
        elapsed = now - self.start
        rate = self.fire_steps / elapsed if elapsed > 0 else 0.0
        left = f", at most {max(self.budget - self.fire_steps, 0) / rate / 60:.0f} min left" if rate > 0 else ""
        newton = f", Newton iteration {step}" if stage == "newton" else ""
        return (f"packing N={self.n}: {stage}, residual {residual:.2e}, p {pressure:.3e} (target {self.target:g}), "
                f"{self.fire_steps} FIRE steps in {elapsed:.0f} s{newton}{left}")

    def __call__(self, stage, step, residual, pressure):
        now = time.perf_counter()
        if self.bar is not None:
            if stage != "newton":
                self.bar.n = min(int(step), self.budget)
            self.bar.set_postfix_str(f"{stage}, residual {residual:.2e}, p {pressure:.3e} (target {self.target:g})",
                                     refresh=True)
        elif now - self.last >= self.EVERY:
            self.last = now
            print(self.line(stage, step, residual, pressure, now), file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        if self.bar is not None:
            self.bar.close()
        return False


def _particles(packing) -> str:
    """"disks" or "spheres": the particles of ``packing`` (its dimension, the width of its positions)."""
    from pipeline.dimension import dimension_of

    return _PARTICLES[dimension_of(packing).d]


def _description(packing, info: dict) -> dict:
    """``info`` (:func:`pipeline.packing.describe_packing`) with the dimension (first) and contact law (last)."""
    from pipeline.dimension import dimension_of
    from pipeline.packing import HERTZ_EXPONENT, contact_exponent_of

    d = dimension_of(packing).d
    alpha = contact_exponent_of(packing)
    law = {2.0: " (harmonic)", HERTZ_EXPONENT: " (Hertzian)"}.get(alpha, "")
    return {"dim": f"{d} ({_PARTICLES[d]})", **info, "contact_exponent": f"{alpha:g}{law}"}


def _print_description(info: dict, path) -> None:
    print(f"packing: {path}")
    width = max(len(k) for k in info)
    for key, value in info.items():
        if isinstance(value, float):
            value = f"{value:.6g}"
        print(f"  {key:<{width}}  {value}")


def _cmd_info(args) -> int:
    from pipeline.packing import describe_packing
    from pipeline.packing_io import read_packing

    packing = read_packing(args.file)
    try:
        info = describe_packing(packing)
    except InputError as exc:  # name the file: describe_packing only sees arrays
        raise InputError(f"{args.file}: {exc}") from None
    _print_description(_description(packing, info), args.file)
    return 0


def _cmd_convert(args) -> int:
    check_output(args.out, args.file)
    from pipeline.packing_io import read_packing, write_packing

    write_packing(read_packing(args.file), args.out)
    print(f"wrote {args.out}")
    return 0


def _cmd_response(args) -> int:
    check_output(args.out, args.packing)
    if args.omega_max <= args.omega_min:
        raise InputError(
            f"--omega-max ({args.omega_max}) must exceed --omega-min ({args.omega_min})"
        )
    from pipeline.datasets import response_dataset
    from pipeline.dimension import dimension_of
    from pipeline.resources import check_memory, response_memory
    from pipeline.storage import write_dataset

    _check_beta(args.beta)
    packing, checked = _balanced_packing(args.packing, args.allow_unbalanced)
    check_memory(response_memory(packing.n_particles, args.n_omega, args.method, dim=dimension_of(packing).d),
                 f"G*(omega) of {packing.n_particles} {_particles(packing)} at {args.n_omega} frequencies by "
                 f"{args.method}")
    ds = response_dataset(
        packing,
        beta=args.beta,
        omega_min=args.omega_min,
        omega_max=args.omega_max,
        n_omega=args.n_omega,
        prestress=args.prestress,
        method=args.method,
        on_failure=args.on_failure,
    )
    ds.attrs.update(checked)
    write_dataset(ds, args.out)
    print(
        f"wrote {args.out}: {ds.sizes['omega']} frequencies, method {ds.attrs['method']}, "
        f"G0 = {ds.attrs['G0']:.6g}, eta0 = {ds.attrs['eta0']:.6g}, "
        f"max residual {float(ds['residual'].max()):.2e}"
    )
    return 0


def _cmd_modes(args) -> int:
    check_output(args.out, args.packing)
    from pipeline.datasets import modes_dataset
    from pipeline.dimension import dimension_of
    from pipeline.resources import check_memory, modes_memory
    from pipeline.storage import write_dataset

    _check_beta(args.beta)
    packing, checked = _balanced_packing(args.packing, args.allow_unbalanced)
    what = "all modes" if args.k is None else f"the {args.k} slowest modes"
    check_memory(modes_memory(packing.n_particles, args.k, args.method, dim=dimension_of(packing).d),
                 f"{what} of {packing.n_particles} {_particles(packing)} by {args.method or 'the default method'}")
    ds = modes_dataset(
        packing,
        beta=args.beta,
        prestress=args.prestress,
        k=args.k,
        method=args.method,
        maxiter=args.maxiter,
    )
    ds.attrs.update(checked)
    write_dataset(ds, args.out)
    print(f"wrote {args.out}: {ds.sizes['mode']} eigenrates by {ds.attrs['method']}")
    return 0


def _cmd_dos(args) -> int:
    check_output(args.out, args.packing)
    from pipeline.dimension import dimension_of
    from pipeline.dos import SLQ_PROBES, check_dos_request, dos_dataset, more_bins_than_modes, resolve_method
    from pipeline.resources import check_disk, check_memory, dos_disk, dos_memory
    from pipeline.storage import write_dataset

    check_dos_request(args.s_min, args.s_max, args.n_bins, args.method, args.beta)
    _check_beta(args.beta)
    options = {name: value for name, value in (("n_probe", args.n_probe), ("lanczos_steps", args.lanczos_steps))
               if value is not None}
    if options and args.method != "slq":
        given = " and ".join(f"--{name.replace('_', '-')}" for name in options)
        raise InputError(f"{given} set the stochastic Lanczos quadrature: give --method slq "
                         f"(not {args.method})")
    packing, checked = _balanced_packing(args.packing, args.allow_unbalanced)
    method = resolve_method(args.method, packing.n_particles)  # N before rattler removal: an upper bound of N'
    what = f"D(s) of {packing.n_particles} {_particles(packing)} in {args.n_bins} bins by {method}"
    check_memory(dos_memory(packing.n_particles, method, args.n_bins, options.get("n_probe", SLQ_PROBES),
                            dim=dimension_of(packing).d), what)
    check_disk(dos_disk(args.n_bins), args.out, what)
    rattlers = int(packing.rattler.sum()) if packing.rattler is not None else 0
    # the d (N' - 1) + 1 relaxation rates (2N' - 1 disks, 3N' - 2 spheres)
    too_many = more_bins_than_modes(args.n_bins, dimension_of(packing).grounded_displacements(
        packing.n_particles - rattlers) + 1)
    if too_many:
        logger.warning("%s", too_many)
    with warnings.catch_warnings():  # warned above, before the computation
        warnings.filterwarnings("ignore", message=r".* bins for .* modes: more bins than", category=JamrheoWarning)
        ds = dos_dataset(packing, beta=args.beta, prestress=args.prestress, s_min=args.s_min, s_max=args.s_max,
                         n_bins=args.n_bins, method=args.method, seed=args.seed, **options)
    ds.attrs.update(checked)
    write_dataset(ds, args.out)
    inside = int(ds["count"].sum())
    print(f"wrote {args.out}: {ds.sizes['s']} bins, {inside} of {ds.attrs['n_modes']} modes in "
          f"[{args.s_min:g}, {args.s_max:g}] by {ds.attrs['method']} in {ds.attrs['wall_time']:.3g} s")
    return 0


def _tqdm_progress(total, description):
    from tqdm import tqdm

    return tqdm(total=total, desc=f"{description:>8}", unit="task", file=sys.stderr,
                disable=None, dynamic_ncols=True)


def _load_config(path):
    from pipeline.config import default_config_path, load_config

    return load_config(path if path is not None else default_config_path())


def _cmd_run(args) -> int:
    if args.scheduler is not None:
        from pipeline.resources import check_scheduler

        check_scheduler(args.scheduler)  # in seconds, before the slow imports
    elif args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    config = _load_config(args.config)
    from pipeline.study import run_study

    summary = run_study(config, results_root=args.results, workers=args.workers,
                        scheduler=args.scheduler, progress=_tqdm_progress)
    for failure in summary.failures:
        print(f"failed: {failure}", file=sys.stderr)
    if not args.no_report:
        report = _write_report(config, args.results, args.bootstrap, args.force)
        print(f"report: {report}")
    print(f"study {config.name}: {summary.line()}")
    return 1 if summary.failed else 0


def _write_report(config, results, bootstrap, force):
    from pipeline.report import write_report
    from pipeline.study import total_wall_time

    n_bootstrap = config.analyses.bootstrap if bootstrap is None else bootstrap
    if config.critical is not None:  # a critical-regime study (issue 24): its own report, from complete sizes
        from pipeline.critical_report import write_critical_report

        return write_critical_report(config, results, n_bootstrap=n_bootstrap, seed=config.analyses.seed,
                                     wall_time=total_wall_time(config, results), force=force)
    return write_report(config, results, n_bootstrap=n_bootstrap, seed=config.analyses.seed,
                        wall_time=total_wall_time(config, results), force=force)


def _check_datasets(config, results, prog: str) -> None:
    """Refuse a report of a study that was never run, or whose merged datasets are corrupt."""
    from pipeline.config import multi_size, size_config, study_sizes
    from pipeline.storage import verify_checksum
    from pipeline.tasks import study_dir

    root = study_dir(config, results)
    # a finite-size study keeps each size's datasets in results/<study>/N<n>/
    roots = [study_dir(size_config(config, n), results) for n in study_sizes(config)] if multi_size(config) else [root]
    present = [r / f"{name}.nc" for r in roots for name in ("gstar", "modes", "dos") if (r / f"{name}.nc").exists()]
    if not present:
        where = f"{root}/N<n>/" if multi_size(config) else str(root)
        raise InputError(f"study {config.name} has no datasets in {where} (gstar.nc, modes.nc, dos.nc): "
                         f"run '{prog} run {config.path}' first")
    for path in present:
        try:
            intact = verify_checksum(path)
        except Exception as exc:  # noqa: BLE001 - netCDF4/HDF5 fail in many ways on a damaged file
            intact, why = False, f"cannot be read ({exc.__class__.__name__})"
        else:
            why = "its data do not match their checksum"
        if intact is False:
            raise InputError(f"{path} is corrupt: {why}; run '{prog} run {config.path}' to merge it again")


def _cmd_report(args) -> int:
    config = _load_config(args.config)
    _check_datasets(config, args.results, args.prog)
    print(f"report: {_write_report(config, args.results, args.bootstrap, args.force)}")
    return 0


def _duration(seconds) -> str:
    """``3.2 s``, ``4.5 min``, ``2.1 h``; ``?`` for None."""
    if seconds is None:
        return "?"
    if seconds < 90:
        return f"{seconds:.1f} s"
    return f"{seconds / 60:.1f} min" if seconds < 5400 else f"{seconds / 3600:.1f} h"


def _cmd_merge(args) -> int:
    from pipeline.study import merge_finished, task_status

    config = _load_config(args.config)
    written = merge_finished(config, results_root=args.results)
    status = task_status(config, results_root=args.results)
    done, total = sum(d for d, _ in status.values()), sum(t for _, t in status.values())
    for n, paths in written.items():
        print(f"N = {n}: " + (", ".join(paths.values()) if paths else "nothing finished to merge"))
    print(f"study {config.name}: {done} of {total} tasks merged or held")
    return 0


def _cmd_status(args) -> int:
    from pipeline.config import multi_size
    from pipeline.study import time_left
    from pipeline.tasks import study_dir

    config = _load_config(args.config)
    rows = time_left(config, results_root=args.results)
    print(f"study {config.name} ({study_dir(config, args.results)}):")
    if multi_size(config):
        print(f"  {'size':<8} {'kind':<9} {'done':>6} {'remaining':>10} {'of':>6}  time left (one worker)")
    else:
        print(f"  {'kind':<9} {'done':>6} {'remaining':>10} {'of':>6}  time left (one worker)")
    for (n, kind), row in rows.items():
        done, total = row["done"], row["total"]
        if row["time_left"] == 0:
            left = "-"
        elif row["time_left"] is None:
            left = "? (no finished task recorded its time)"
        else:
            left = f"{_duration(row['time_left'])} (median {_duration(row['median_wall_time'])} of {row['recorded']})"
        size = f"{f'N={n}':<8} " if multi_size(config) else ""
        print(f"  {size}{kind:<9} {done:>6} {total - done:>10} {total:>6}  {left}")
    done = sum(r["done"] for r in rows.values())
    total = sum(r["total"] for r in rows.values())
    unknown = [r for r in rows.values() if r["time_left"] is None]
    left = sum(r["time_left"] for r in rows.values() if r["time_left"] is not None)
    pending = [r for r in rows.values() if r["time_left"]]  # remaining, with a known time
    known = (_duration(left) if pending else "?") + (" + unknown" if unknown and pending else "")
    label = f"{'all':<8} {'':<9}" if multi_size(config) else f"{'all':<9}"
    print(f"  {label} {done:>6} {total - done:>10} {total:>6}  {known if done < total else '-'}")
    return 0


# --------------------------------------------------------------------------- parser
def program_name(argv0: str | None = None) -> str:
    """The name the usage line shows: ``jamrheo`` for the console script, else ``python -m pipeline``.

    Parameters
    ----------
    argv0 : str, optional
        The program path (default ``sys.argv[0]``).

    Examples
    --------
    >>> program_name("/usr/local/bin/jamrheo"), program_name("/src/pipeline/__main__.py")
    ('jamrheo', 'python -m pipeline')
    """
    path = Path(sys.argv[0] if argv0 is None else argv0)
    return "jamrheo" if path.stem == "jamrheo" else "python -m pipeline"


_FORMATS = (".nc (netCDF), .xyz/.extxyz (extended XYZ), .gsd (HOOMD-blue), .data (LAMMPS data), "
            "anything else text (x y radius)")
_FORCE = ("replace the study's report even if the new one has fewer results than the one there "
          "(refused otherwise)")
_UNBALANCED = ("accept a packing out of force balance (force residual above 1e-8); recorded in the "
               "output's attributes (allow_unbalanced = 1)")


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of every subcommand; ``prog`` defaults to :func:`program_name`."""
    parser = _Parser(
        prog=program_name() if prog is None else prog,
        description="jamrheo: linear viscoelastic response of jammed soft-disk packings.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    parser.add_argument("--version", action=_VersionAction,
                        help="print the version and whether it is a release or a development build, and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND", parser_class=_Parser)
    _add_packing_commands(sub)
    _add_solver_commands(sub)
    _add_study_commands(sub)
    return parser


def _add_packing_commands(sub) -> None:
    """The subcommands of one packing file: pack (make it), info (its contacts and pressure), convert."""
    p = sub.add_parser("pack", help="make one jammed packing at a target pressure",
                       description="Make one jammed packing of N disks (or spheres, --dim 3) at a target pressure "
                                   "(FIRE energy minimisation; rattlers identified and recorded). A packing "
                                   "that runs longer than a minute saves its state to OUT.resume every minute; "
                                   "the same command run again resumes from it and makes the same packing, "
                                   "and the file is removed once OUT is written.")
    p.add_argument("--n", type=_particle_count, required=True,
                   help=f"number of disks or spheres (>= {MIN_PARTICLES}; spheres: ~48 or more)")
    p.add_argument("--dim", type=int, choices=DIMENSIONS, default=2,
                   help="dimension: 2 (disks in a periodic square, the default) or 3 (spheres in a periodic cube)")
    p.add_argument("--pressure", type=_finite_float, required=True,
                   help="target pressure p in units of k (1e-9 <= p <= 0.1, where the model of small "
                        "overlaps holds)")
    p.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed (default 0)")
    p.add_argument("--distribution", choices=names.DISTRIBUTIONS, default="bidisperse",
                   help="size distribution: 50:50 bidisperse with radius ratio 1.4 (default), "
                        "or flat polydisperse")
    p.add_argument("--polydispersity", type=_positive_float, default=0.2,
                   help="relative width of the flat polydisperse distribution (default 0.2)")
    p.add_argument("--protocol", default=None,
                   help="jamming protocol, a name in pipeline.jamming.PROTOCOLS: 'ladder' (the default: "
                        "the same parameters at every N), 'ladder-stable' (the same with a FIRE time step "
                        "inside the stability limit of spheres: 3-4x faster for --dim 3; disks as 'ladder') or "
                        "'fire' (the N-dependent protocol before issue 22)")
    p.add_argument("--contact-exponent", type=_finite_float, default=None,
                   help="alpha of the contact law V = (k / alpha) delta^alpha, in (1, 4]: 2 harmonic (the "
                        "default), 2.5 Hertzian disks or spheres")
    p.add_argument("--out", required=True, help=f"output file: {_FORMATS}")
    p.set_defaults(func=_cmd_pack)

    p = sub.add_parser("info", help="print N, rattlers, phi, p, z, Delta z, the force residual and the contact "
                                    "exponent of a packing",
                       description="Recompute contacts, rattlers, pressure and force residual of a "
                                   "packing file from positions and radii and print them.")
    p.add_argument("file", help=f"packing file: {_FORMATS} (detected from the content)")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("convert", help="convert a packing between netCDF, text, extended XYZ, GSD and LAMMPS data",
                       description="Read a packing file of any format and write it in the format "
                                   "given by the extension of --out.")
    p.add_argument("file", help="input packing file (format detected from the content)")
    p.add_argument("--out", required=True, help=f"output file: {_FORMATS}; not the input")
    p.set_defaults(func=_cmd_convert)


def _add_solver_commands(sub) -> None:
    """The subcommands that solve one packing: response (G*, eq. osc_eom), modes and dos (eq. geneigprob)."""
    p = sub.add_parser("response", help="complex shear modulus G*(omega) of one packing",
                       description="Solve (K + i omega B) Q = sigma (paper eq. osc_eom) on a log grid of "
                                   "frequencies and write G'(omega), G''(omega) and residuals to netCDF.")
    p.add_argument("packing", help="packing file (any format of 'info'); rattlers are removed first")
    p.add_argument("--beta", type=_nonnegative_float, default=1.0,
                   help="damping ratio b_perp/b_par (0 <= beta <= 1e12, default 1)")
    p.add_argument("--omega-min", type=_positive_float, default=1e-5, help="lowest frequency (tau0 = 1)")
    p.add_argument("--omega-max", type=_positive_float, default=1e2, help="highest frequency")
    p.add_argument("--n-omega", type=_positive_int, default=36, help="number of log-spaced frequencies")
    p.add_argument("--prestress", action="store_true", help="include the pre-stress term of eq. V")
    p.add_argument("--method", choices=names.RESPONSE_METHODS, default="auto",
                   help="solver (default auto)")
    p.add_argument("--on-failure", choices=names.FAILURE_POLICIES, default="fallback",
                   help="when an iterative solve does not converge: fall back to direct (default) or fail")
    p.add_argument("--allow-unbalanced", action="store_true", help=_UNBALANCED)
    p.add_argument("--out", required=True, help="output netCDF file (not the input)")
    p.set_defaults(func=_cmd_response)

    p = sub.add_parser("modes", help="relaxational eigenrates, eta_n and Gamma_n of one packing",
                       description="Solve (K + s B) v = 0 (paper eq. geneigprob) and write eigenrates, "
                                   "mode viscosities, shear couplings and non-affinities to netCDF.")
    p.add_argument("packing", help="packing file (any format of 'info'); rattlers are removed first")
    p.add_argument("--beta", type=_nonnegative_float, default=1.0, help="damping ratio (0 <= beta <= 1e12, default 1)")
    p.add_argument("--prestress", action="store_true", help="include the pre-stress term of eq. V")
    p.add_argument("--k", type=_positive_int, default=None, help="number of slowest modes (default: all, dense)")
    p.add_argument("--method", choices=names.MODES_METHODS, default=None,
                   help="eigensolver (default: dense for all modes, block-krylov for --k, "
                        "the benchmark's fastest; shift-invert is ARPACK's Lanczos, lobpcg the AMG-preconditioned "
                        "alternative)")
    p.add_argument("--maxiter", type=_positive_int, default=None,
                   help="iteration limit of lobpcg / shift-invert / block-krylov (default: the method's own)")
    p.add_argument("--allow-unbalanced", action="store_true", help=_UNBALANCED)
    p.add_argument("--out", required=True, help="output netCDF file (not the input)")
    p.set_defaults(func=_cmd_modes)

    p = sub.add_parser("dos", help="relaxational density of states D(s) of one packing, from bin counts",
                       description="Count the eigenrates of (K + s B) v = 0 (paper eq. geneigprob) in log-spaced "
                                   "bins, exactly (dense eigenvalues, or spectrum slicing: one sparse LDL^T per "
                                   "bin edge, Sylvester's law of inertia, no eigenvectors), and write count(s), "
                                   "dos(s) = count / (n_modes * width), dos_error(s), s_lower(s), s_upper(s) to "
                                   "netCDF.")
    p.add_argument("packing", help="packing file (any format of 'info'); rattlers are removed first")
    p.add_argument("--beta", type=_nonnegative_float, default=1.0, help="damping ratio (0 <= beta <= 1e12, default 1)")
    p.add_argument("--prestress", action="store_true", help="include the pre-stress term of eq. V")
    p.add_argument("--s-min", type=_positive_float, required=True, help="lowest bin edge (rate, 1/tau0)")
    p.add_argument("--s-max", type=_positive_float, required=True, help="highest bin edge (> --s-min)")
    p.add_argument("--n-bins", type=_positive_int, required=True, help="number of log-spaced bins")
    p.add_argument("--method", choices=names.DOS_METHODS, default="auto",
                   help="dense eigenvalues, spectrum slicing, stochastic Lanczos quadrature (estimates with "
                        "errors, unresolved bins NaN), or auto (default: dense for small packings, slicing above)")
    p.add_argument("--seed", type=_nonnegative_int, default=0,
                   help="seed of the probe vectors of slicing (its certificate) and slq (default 0)")
    p.add_argument("--n-probe", type=_number(int, 2, strict=False), default=None,
                   help="probe vectors of slq (>= 2; default 30): its errors fall as 1/sqrt(n_probe)")
    p.add_argument("--lanczos-steps", type=_number(int, 4, strict=False), default=None,
                   help="Lanczos steps per probe of slq (>= 4, at most 2N'-1; default 150): more resolve "
                        "more bins at the spectrum's edges")
    p.add_argument("--allow-unbalanced", action="store_true", help=_UNBALANCED)
    p.add_argument("--out", required=True, help="output netCDF file (not the input)")
    p.set_defaults(func=_cmd_dos)


def _add_study_commands(sub) -> None:
    """The subcommands of a study config: run, report, merge, status."""
    p = sub.add_parser("run", help="run (or resume) a study from a TOML config",
                       description="Make the study's packings, compute response and modes for every "
                                   "requested beta and omega, and merge them into results/<study>/"
                                   "{gstar,modes,dos}.nc. Finished tasks are skipped, so an interrupted "
                                   "run resumes where it stopped.")
    p.add_argument("config", nargs="?", default=None,
                   help="study config (default: the embedded configs/quick.toml)")
    p.add_argument("--workers", type=int, default=1, help="local worker processes (default 1)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="address of a running Dask distributed scheduler, e.g. tcp://host:8786")
    p.add_argument("--results", default="results", help="results root directory (default results/)")
    p.add_argument("--no-report", action="store_true", help="don't write the report at the end")
    p.add_argument("--force", action="store_true", help=_FORCE)
    p.add_argument("--bootstrap", type=_positive_int, default=None,
                   help="bootstrap replicates for the report's error bars (default: the config's)")
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser("report", help="analyse a study's datasets and write report.md, summary.json, figures",
                       description="Run the config's analyses on results/<study>/{gstar,modes,dos}.nc and "
                                   "write results/<study>/report.md, summary.json and figures/*.png. "
                                   "A fit that fails is reported with its reason.")
    p.add_argument("config", nargs="?", default=None, help="study config (default: configs/quick.toml)")
    p.add_argument("--results", default="results", help="results root directory (default results/)")
    p.add_argument("--bootstrap", type=_positive_int, default=None,
                   help="bootstrap replicates for the error bars (default: the config's [analyses] bootstrap)")
    p.add_argument("--force", action="store_true", help=_FORCE)
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("merge", help="merge what a study has finished into its datasets, without running",
                       description="Merge every finished task of the study (its task files, and what the "
                                   "ledger tasks.nc of an earlier merge holds) into results/<study>/"
                                   "{gstar,modes,dos}.nc and the ledger. A stopped long study commits its "
                                   "partial results this way; 'run' resumes from them on any machine.")
    p.add_argument("config", nargs="?", default=None, help="study config (default: configs/quick.toml)")
    p.add_argument("--results", default="results", help="results root directory (default results/)")
    p.set_defaults(func=_cmd_merge)

    p = sub.add_parser("status", help="show what is done and what remains of a study, without running",
                       description="List, per task kind (and per size of a finite-size study), how many "
                                   "task files of the study are present and valid, how many remain, and the "
                                   "time they will take on one worker: the remaining count times the median "
                                   "wall time of the finished tasks of the same size and kind.")
    p.add_argument("config", nargs="?", default=None, help="study config (default: configs/quick.toml)")
    p.add_argument("--results", default="results", help="results root directory (default results/)")
    p.set_defaults(func=_cmd_status)


def _configure_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity == 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


#: Optional modules that only ``run --scheduler`` needs. xarray imports dask.array whenever it
#: makes a variable, if dask is installed (the ``cluster`` extra), and dask.distributed when it
#: writes a file: ~1 s of start-up that no other subcommand uses.
CLUSTER_MODULES = ("dask", "distributed")


@contextlib.contextmanager
def _without(modules):
    """Make ``import`` of ``modules`` fail (``sys.modules[name] = None``) inside the block.

    Libraries that import them optionally then run without; a module
    already imported is left alone, and the entries are removed afterwards.
    Nothing is blocked once xarray is imported (``main`` called in a session
    that uses it): xarray caches whether dask is available.
    """
    added = [] if "xarray" in sys.modules else [name for name in modules if name not in sys.modules]
    for name in added:
        sys.modules[name] = None
    try:
        yield
    finally:
        for name in added:
            if sys.modules.get(name, 0) is None:
                del sys.modules[name]


def main(argv=None) -> int:
    """Entry point of ``python -m pipeline`` and of the ``jamrheo`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(_join_negative_values(list(sys.argv[1:] if argv is None else argv)))
    args.prog = parser.prog
    _configure_logging(args.verbose)
    needs_cluster = args.command == "run" and args.scheduler is not None
    try:
        with contextlib.nullcontext() if needs_cluster else _without(CLUSTER_MODULES):
            return int(args.func(args) or 0)
    except JamrheoError as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{parser.prog} {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # stdout closed early (``| head``): stop quietly, as other tools do
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141
