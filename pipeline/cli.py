"""The jamrheo command line: ``python -m pipeline SUBCOMMAND ...`` or ``jamrheo SUBCOMMAND ...``.

Only this module configures logging handlers and progress bars. Every
:class:`~pipeline.errors.JamrheoError` (and every argument error) ends the
program with a single line on stderr and a non-zero exit status. The
library is imported inside the subcommands, so that ``--help`` and argument
errors answer at once.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

from pipeline.errors import InputError, JamrheoError

logger = logging.getLogger(__name__)


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are a single line (no usage dump)."""

    def error(self, message):
        """Exit with status 2 and the one line ``PROG: error: MESSAGE`` (argparse API)."""
        self.exit(2, f"{self.prog}: error: {message}\n")


def _number(kind, minimum, strict):
    """Argparse type: a finite ``kind`` (float or int) that is > (strict) or >= ``minimum``."""

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            noun = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"not {noun}: {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
        if minimum is not None and (value <= minimum if strict else value < minimum):
            raise argparse.ArgumentTypeError(f"must be {'>' if strict else '>='} {minimum}, got {text}")
        return value

    return parse


_positive_float = _number(float, 0, strict=True)
_nonnegative_float = _number(float, 0, strict=False)
_positive_int = _number(int, 0, strict=True)
_nonnegative_int = _number(int, 0, strict=False)


# --------------------------------------------------------------------------- handlers
def _cmd_pack(args) -> int:
    from pipeline.jamming import make_packing
    from pipeline.packing import describe_packing
    from pipeline.packing_io import write_packing

    packing = make_packing(
        args.n,
        args.pressure,
        seed=args.seed,
        distribution=args.distribution,
        polydispersity=args.polydispersity,
    )
    write_packing(packing, args.out)
    _print_description(describe_packing(packing), args.out)
    return 0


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
    _print_description(info, args.file)
    return 0


def _cmd_convert(args) -> int:
    from pipeline.packing_io import read_packing, write_packing

    write_packing(read_packing(args.file), args.out)
    print(f"wrote {args.out}")
    return 0


def _cmd_response(args) -> int:
    from pipeline.datasets import response_dataset
    from pipeline.packing_io import read_packing
    from pipeline.storage import write_dataset

    if args.omega_max <= args.omega_min:
        raise InputError(
            f"--omega-max ({args.omega_max}) must exceed --omega-min ({args.omega_min})"
        )
    ds = response_dataset(
        read_packing(args.packing),
        beta=args.beta,
        omega_min=args.omega_min,
        omega_max=args.omega_max,
        n_omega=args.n_omega,
        prestress=args.prestress,
        method=args.method,
        on_failure=args.on_failure,
    )
    write_dataset(ds, args.out)
    print(
        f"wrote {args.out}: {ds.sizes['omega']} frequencies, method {ds.attrs['method']}, "
        f"G0 = {ds.attrs['G0']:.6g}, eta0 = {ds.attrs['eta0']:.6g}, "
        f"max residual {float(ds['residual'].max()):.2e}"
    )
    return 0


def _cmd_modes(args) -> int:
    from pipeline.datasets import modes_dataset
    from pipeline.packing_io import read_packing
    from pipeline.storage import write_dataset

    ds = modes_dataset(
        read_packing(args.packing),
        beta=args.beta,
        prestress=args.prestress,
        k=args.k,
        method=args.method,
    )
    write_dataset(ds, args.out)
    print(f"wrote {args.out}: {ds.sizes['mode']} eigenrates by {ds.attrs['method']}")
    return 0


def _tqdm_progress(total, description):
    from tqdm import tqdm

    return tqdm(total=total, desc=f"{description:>8}", unit="task", file=sys.stderr,
                disable=None, dynamic_ncols=True)


def _load_config(path):
    from pipeline.config import default_config_path, load_config

    return load_config(path if path is not None else default_config_path())


def _cmd_run(args) -> int:
    from pipeline.study import run_study

    config = _load_config(args.config)
    if args.scheduler is None and args.workers < 1:
        raise InputError(f"--workers must be >= 1, got {args.workers}")
    summary = run_study(config, results_root=args.results, workers=args.workers,
                        scheduler=args.scheduler, progress=_tqdm_progress)
    for failure in summary.failures:
        print(f"failed: {failure}", file=sys.stderr)
    if not args.no_report:
        report = _write_report(config, args.results, args.bootstrap)
        print(f"report: {report}")
    print(f"study {config.name}: {summary.line()}")
    return 1 if summary.failed else 0


def _write_report(config, results, bootstrap):
    from pipeline.report import write_report
    from pipeline.study import total_wall_time

    n_bootstrap = config.analyses.bootstrap if bootstrap is None else bootstrap
    return write_report(config, results, n_bootstrap=n_bootstrap, seed=config.analyses.seed,
                        wall_time=total_wall_time(config, results))


def _cmd_report(args) -> int:
    config = _load_config(args.config)
    print(f"report: {_write_report(config, args.results, args.bootstrap)}")
    return 0


def _cmd_status(args) -> int:
    from pipeline.study import task_status
    from pipeline.tasks import study_dir

    config = _load_config(args.config)
    status = task_status(config, results_root=args.results)
    print(f"study {config.name} ({study_dir(config, args.results)}):")
    for kind, (done, total) in status.items():
        print(f"  {kind:<9} {done:>6} done  {total - done:>6} remaining  (of {total})")
    done = sum(d for d, _ in status.values())
    total = sum(t for _, t in status.values())
    print(f"  {'all':<9} {done:>6} done  {total - done:>6} remaining  (of {total})")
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


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The argument parser of every subcommand; ``prog`` defaults to :func:`program_name`."""
    parser = _Parser(
        prog=program_name() if prog is None else prog,
        description="jamrheo: linear viscoelastic response of jammed soft-disk packings.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", required=True, metavar="SUBCOMMAND", parser_class=_Parser)

    p = sub.add_parser("pack", help="make one jammed packing at a target pressure",
                       description="Make one jammed packing of N disks at a target pressure "
                                   "(FIRE energy minimisation; rattlers identified and recorded).")
    p.add_argument("--n", type=_positive_int, required=True, help="number of disks (>= 16)")
    p.add_argument("--pressure", type=_positive_float, required=True, help="target pressure p in units of k (> 0)")
    p.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed (default 0)")
    p.add_argument("--distribution", choices=["bidisperse", "polydisperse"], default="bidisperse",
                   help="size distribution: 50:50 bidisperse with radius ratio 1.4 (default), "
                        "or flat polydisperse")
    p.add_argument("--polydispersity", type=_positive_float, default=0.2,
                   help="relative width of the flat polydisperse distribution (default 0.2)")
    p.add_argument("--out", required=True, help="output file: .nc (netCDF) or .txt (x y radius)")
    p.set_defaults(func=_cmd_pack)

    p = sub.add_parser("info", help="print N, rattlers, phi, p, z, Delta z and the force residual of a packing",
                       description="Recompute contacts, rattlers, pressure and force residual of a "
                                   "packing file (netCDF or text) from positions and radii and print them.")
    p.add_argument("file", help="packing file (.nc or text)")
    p.set_defaults(func=_cmd_info)

    p = sub.add_parser("convert", help="convert a packing between netCDF and text",
                       description="Read a packing file of either format and write it in the format "
                                   "given by the extension of --out (.nc or .txt).")
    p.add_argument("file", help="input packing file")
    p.add_argument("--out", required=True, help="output file (.nc or .txt)")
    p.set_defaults(func=_cmd_convert)

    p = sub.add_parser("response", help="complex shear modulus G*(omega) of one packing",
                       description="Solve (K + i omega B) Q = sigma (paper eq. osc_eom) on a log grid of "
                                   "frequencies and write G'(omega), G''(omega) and residuals to netCDF.")
    p.add_argument("packing", help="packing file (.nc or text); rattlers are removed first")
    p.add_argument("--beta", type=_nonnegative_float, default=1.0, help="damping ratio b_perp/b_par (>= 0, default 1)")
    p.add_argument("--omega-min", type=_positive_float, default=1e-5, help="lowest frequency (tau0 = 1)")
    p.add_argument("--omega-max", type=_positive_float, default=1e2, help="highest frequency")
    p.add_argument("--n-omega", type=_positive_int, default=36, help="number of log-spaced frequencies")
    p.add_argument("--prestress", action="store_true", help="include the pre-stress term of eq. V")
    p.add_argument("--method", choices=["direct", "amg", "spectral", "krylov", "auto"], default="auto",
                   help="solver (default auto)")
    p.add_argument("--on-failure", choices=["fallback", "fail"], default="fallback",
                   help="when an iterative solve does not converge: fall back to direct (default) or fail")
    p.add_argument("--out", required=True, help="output netCDF file")
    p.set_defaults(func=_cmd_response)

    p = sub.add_parser("modes", help="relaxational eigenrates, eta_n and Gamma_n of one packing",
                       description="Solve (K + s B) v = 0 (paper eq. geneigprob) and write eigenrates, "
                                   "mode viscosities, shear couplings and non-affinities to netCDF.")
    p.add_argument("packing", help="packing file (.nc or text); rattlers are removed first")
    p.add_argument("--beta", type=_nonnegative_float, default=1.0, help="damping ratio (>= 0, default 1)")
    p.add_argument("--prestress", action="store_true", help="include the pre-stress term of eq. V")
    p.add_argument("--k", type=_positive_int, default=None, help="number of slowest modes (default: all, dense)")
    p.add_argument("--method", choices=["dense", "lobpcg", "shift-invert"], default=None,
                   help="eigensolver (default: dense for all modes, shift-invert for --k, "
                        "the benchmark's fastest; lobpcg is the AMG-preconditioned alternative)")
    p.add_argument("--out", required=True, help="output netCDF file")
    p.set_defaults(func=_cmd_modes)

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
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("status", help="show what is done and what remains of a study, without running",
                       description="List, per task kind, how many task files of the study are present "
                                   "and valid and how many remain.")
    p.add_argument("config", nargs="?", default=None, help="study config (default: configs/quick.toml)")
    p.add_argument("--results", default="results", help="results root directory (default results/)")
    p.set_defaults(func=_cmd_status)

    return parser


def _configure_logging(verbosity: int) -> None:
    level = logging.WARNING if verbosity == 0 else logging.INFO if verbosity == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


def main(argv=None) -> int:
    """Entry point of ``python -m pipeline`` and of the ``jamrheo`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _configure_logging(args.verbose)
    try:
        return int(args.func(args) or 0)
    except JamrheoError as exc:
        print(f"{parser.prog} {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"{parser.prog} {args.command}: interrupted", file=sys.stderr)
        return 130
