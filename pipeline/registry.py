"""Method specs: the one record a solver family's registry holds per method.

The three method families (G* of :mod:`pipeline.response_methods`, the
eigensolvers of :mod:`pipeline.modes_methods`, the D(s) counters of
:mod:`pipeline.dos_methods`) each keep one registry, ``METHODS``: a mapping
from the method's name (the one of :mod:`pipeline.names`) to a frozen
:class:`MethodSpec`.  Dispatch (:func:`pipeline.response.complex_shear_modulus`,
:func:`pipeline.modes.relaxational_modes`, :func:`pipeline.dos.dos_counts`)
reads nothing about a method but its spec, and so does the memory estimate
(:func:`pipeline.resources.response_memory`, :func:`~pipeline.resources.modes_memory`,
:func:`~pipeline.resources.dos_memory`, from each spec's ``memory``), so adding a
method is adding its function and one spec entry. Each family also keeps one
:class:`AutoRule`, ``AUTO``: the method it takes when the caller names none
(``auto``; the eigensolvers' ``method=None``) and the methods that rule may
return, which bound the memory of ``auto`` before the choice can be made.

Method options are passed the same way in the three families: one
``options`` mapping (as :func:`scipy.optimize.minimize` takes them), checked
against the spec's ``options`` by :meth:`MethodSpec.accept` (an unknown
option is an :class:`~pipeline.errors.InputError` naming the ones the method
takes).
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable, Mapping

from pipeline.errors import InputError

__all__ = ["MethodSpec", "AutoRule", "WHEN_UNCONVERGED", "check_registry", "spec_of"]

#: What a spec may say of its unconverged results: ``raise`` (an error whatever the caller's policy), or the
#: name of the method of the same registry that solves them again (G*: ``direct``, the reference).
WHEN_UNCONVERGED = ("raise", "direct")


@dataclasses.dataclass(frozen=True)
class MethodSpec:
    """Everything dispatch needs to know about one method.

    Attributes
    ----------
    name : str
        The registry key (a name of :mod:`pipeline.names`).
    function : callable
        The method, called with the family's signature plus ``**options``.
    options : tuple of str
        The method options it accepts (keyword parameters of ``function``; their defaults are the
        function's own).
    tol : float or None
        Default tolerance of the method (None: the family's, from its public signature).
    when_unconverged : str
        ``raise``, or the method that solves unconverged results again (:data:`WHEN_UNCONVERGED`).
    dense : bool
        Needs the dense matrices (refused beyond :data:`pipeline.names.DENSE_MAX_PARTICLES`).
    all_modes : bool
        (Eigensolvers) can return every mode, so ``k`` may be None.
    spare_modes : int
        (Eigensolvers) ``k`` may be at most ``n_modes - spare_modes`` (ARPACK needs k < n - 1).
    memory : callable
        The estimate of the extra bytes the method allocates, from the shapes alone, in the family's
        signature: G* ``memory(n_particles, n_omega)``, eigensolvers ``memory(n_particles, k)`` (``k``
        None: all modes), D(s) ``memory(n_particles, n_bins, n_probe)``; an int (built from the pieces of
        :mod:`pipeline.memory_model`, read by :mod:`pipeline.resources`). Required: a spec without one is
        incomplete (:meth:`problems`).
    """

    name: str
    function: Callable
    options: tuple[str, ...] = ()
    tol: float | None = None
    when_unconverged: str = "raise"
    dense: bool = False
    all_modes: bool = False
    spare_modes: int = 0
    memory: Callable | None = None

    def accept(self, options: Mapping | None) -> dict:
        """``options`` as a dict, checked against the spec's ``options`` (InputError naming the unknown one)."""
        if options is None:
            return {}
        if not isinstance(options, Mapping):
            raise InputError(f"options of method {self.name!r} must be a mapping, got {type(options).__name__}")
        unknown = [key for key in options if key not in self.options]
        if unknown:
            takes = ", ".join(self.options) if self.options else "none"
            raise InputError(f"method {self.name!r} takes no option {unknown[0]!r} (its options: {takes})")
        return dict(options)

    def problems(self, registry: Mapping) -> list[str]:
        """What is missing or inconsistent in this spec (empty if complete), ``registry`` its family's."""
        out = []
        if not isinstance(self.name, str) or registry.get(self.name) is not self:
            out.append(f"{self.name!r} is not registered under its name")
        if not callable(self.function):
            out.append(f"{self.name}: function {self.function!r} is not callable")
            return out
        params = inspect.signature(self.function).parameters
        for option in self.options:
            p = params.get(option)
            if p is None or p.kind not in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD) or p.default is p.empty:
                out.append(f"{self.name}: option {option!r} is not a keyword parameter with a default of "
                           f"{self.function.__name__}")
        if self.tol is not None and not (isinstance(self.tol, float) and 0 < self.tol < 1):
            out.append(f"{self.name}: tol {self.tol!r} not in (0, 1)")
        if self.when_unconverged not in WHEN_UNCONVERGED:
            out.append(f"{self.name}: when_unconverged {self.when_unconverged!r} not one of {WHEN_UNCONVERGED}")
        elif self.when_unconverged != "raise" and self.when_unconverged not in registry:
            out.append(f"{self.name}: falls back to {self.when_unconverged!r}, which is not registered")
        if not (isinstance(self.spare_modes, int) and self.spare_modes >= 0):
            out.append(f"{self.name}: spare_modes {self.spare_modes!r} must be an integer >= 0")
        if not callable(self.memory):
            out.append(f"{self.name}: no memory estimate (memory {self.memory!r} is not callable)")
        return out


@dataclasses.dataclass(frozen=True)
class AutoRule:
    """The method a family takes when the caller names none, and the methods it may take.

    Attributes
    ----------
    choose : callable
        Returns a registered name from the family's arguments: G* ``choose(system, omega)``,
        eigensolvers ``choose(k)``, D(s) ``choose(n_particles, dense_below)``.
    candidates : tuple of str
        Every name ``choose`` may return. A memory estimate of ``auto`` made where ``choose`` cannot
        be asked (the G* rule needs the system) is the largest of theirs.
    """

    choose: Callable[..., str]
    candidates: tuple[str, ...]

    def problems(self, registry: Mapping) -> list[str]:
        """What is inconsistent with ``registry`` (empty if nothing)."""
        out = [] if callable(self.choose) else [f"auto: choose {self.choose!r} is not callable"]
        if not self.candidates:
            out.append("auto: no candidates")
        out += [f"auto may choose {name!r}, which is not registered" for name in self.candidates
                if name not in registry]
        return out


def check_registry(registry: Mapping, names: tuple[str, ...], where: str, auto: AutoRule | None = None,
                   dense: tuple[str, ...] | None = None) -> None:
    """Raise ImportError unless ``registry`` holds complete specs under exactly ``names`` (in that order).

    ``auto``: the family's :class:`AutoRule`, whose candidates must be registered. ``dense``: the list
    of :mod:`pipeline.names` that says which methods need the dense matrices (the config reads it,
    without importing the solvers): it must be exactly the specs with ``dense``.
    """
    if tuple(registry) != tuple(names):
        raise ImportError(f"{where} {tuple(registry)} differs from pipeline.names {tuple(names)}")
    if dense is not None:
        marked = tuple(name for name, spec in registry.items() if getattr(spec, "dense", False))
        if marked != tuple(dense):
            raise ImportError(f"{where}: the dense methods {marked} differ from pipeline.names {tuple(dense)}")
    problems = [p for spec in registry.values()
                for p in (spec.problems(registry) if isinstance(spec, MethodSpec) else [f"{spec!r} is no MethodSpec"])]
    if auto is not None:
        problems += auto.problems(registry)
    if problems:
        raise ImportError(f"{where}: " + "; ".join(problems))


def spec_of(registry: Mapping, method: str, what: str) -> MethodSpec:
    """The spec of ``method`` in ``registry``; an unregistered name is an InputError in one line.

    ``what`` names the family in the message (``"G* method"``, ``"eigensolver"``, ``"D(s) method"``).

    Examples
    --------
    >>> spec_of({}, "magic", "G* method")
    Traceback (most recent call last):
    ...
    pipeline.errors.InputError: unknown G* method 'magic'; choose one of: none registered
    """
    try:
        return registry[method]
    except (KeyError, TypeError):
        known = ", ".join(registry) or "none registered"
        raise InputError(f"unknown {what} {method!r}; choose one of: {known}") from None
