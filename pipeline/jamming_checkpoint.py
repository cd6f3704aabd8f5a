"""Resume files of the jamming protocol: a packing interrupted mid-FIRE goes on where it stopped.

Near jamming one packing of N = 16384 disks takes tens of minutes to hours of FIRE
(``results/benchmarks/packing_notes.md``), longer than a worker may live. With
``make_packing(..., checkpoint=path)`` the state of the protocol is written to ``path``
every ``every`` seconds of wall time, between two FIRE kernel calls, and a later call with
the same arguments and the same path starts from it instead of from the random initial
state. The packing it returns is the one an uninterrupted run returns, bit for bit:

* the file holds everything a FIRE stage carries from one kernel call to the next (the
  reference positions and box, FIRE's velocities and controls, the parallel kernel's
  Verlet list, the step and iteration counters), where the protocol is (a rung of the
  ladder, or the attempt at the target with its hand-over residual), and how far into
  the stage and its step budget the run was;
* the serial kernel builds a new Verlet list at every call, and the calls of a stage have
  a fixed size, so the resumed calls are the calls the run would have made; the parallel
  kernel's trajectory depends neither on the calls' sizes nor on the thread count
  (:class:`pipeline.jamming.ThreadChoice`), which is therefore not saved;
* a checkpoint is used only if its key matches: every argument of ``make_packing``,
  the protocol's parameters, the chunking and kernel-choice constants, and a fingerprint
  of the jamming code (the syntax trees of :mod:`pipeline.jamming`, :mod:`kernels.jamming`
  and :mod:`kernels.jamming3d` without their docstrings, so that an edit of a comment or
  a docstring keeps a checkpoint and an edit of the code does not). A checkpoint that
  does not match, or cannot be read, is ignored with a warning and overwritten by the
  next save: a packing is never made of two codes' halves.

Only the FIRE stages are checkpointed (they are nearly all of the time); a run stopped
during a Newton polish resumes from the FIRE call before it. What is not restored is
the error text of an earlier failed attempt (a run that resumes and then fails reports
its last attempt only).

The file is written atomically (:func:`pipeline.storage.atomic_path`): a run killed
while saving leaves the previous checkpoint. :func:`pipeline.jamming.make_packing` does
not remove it: the caller does once the packing is stored (``remove``), so that a
packing is never lost between its return and its file.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.util
import io
import json
import logging
import time
import zipfile
from pathlib import Path

import numpy as np

from pipeline.storage import atomic_path

logger = logging.getLogger(__name__)

#: seconds of wall time between two saves (at most one FIRE chunk, ~0.2 s, later)
CHECKPOINT_SECONDS = 60.0
#: the format of the file; a file of another format is ignored
FORMAT = 1
#: the arrays of a JammingState a FIRE stage carries between its kernel calls
_ARRAYS = ("reference", "velocity", "fire_control")
#: its scalars
_SCALARS = ("box_reference", "log_strain", "skin", "box_mass", "fire_steps", "newton_iterations",
            "saddle_escapes")
#: the code whose change invalidates a checkpoint (modules, found where they are installed)
_SOURCES = ("pipeline.jamming", "kernels.jamming", "kernels.jamming3d")


def _strip_docstrings(tree: ast.AST) -> ast.AST:
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]
    return tree


@functools.lru_cache(maxsize=1)
def code_fingerprint() -> str:
    """SHA-256 of the jamming code's syntax trees without docstrings (comments are not in them).

    Examples
    --------
    >>> len(code_fingerprint())
    64
    """
    digest = hashlib.sha256()
    for name in _SOURCES:
        source = Path(importlib.util.find_spec(name).origin).read_text()  # the file, without importing it
        tree = _strip_docstrings(ast.parse(source))
        digest.update(name.encode())
        digest.update(ast.dump(tree, include_attributes=False).encode())
    return digest.hexdigest()


class PackingCheckpoint:
    """The resume file of one :func:`pipeline.jamming.make_packing` call.

    Parameters
    ----------
    path : str or Path
        The file (written atomically; its directory is created).
    key : dict
        What the run is: JSON-serialisable, compared whole on :meth:`load`.
    every : float
        Seconds of wall time between saves (0: at every FIRE call).
    """

    def __init__(self, path, key: dict, every: float = CHECKPOINT_SECONDS):
        self.path = Path(path)
        self.key = json.loads(json.dumps({**key, "format": FORMAT, "code": code_fingerprint()},
                                         sort_keys=True))
        self.every = float(every)
        self.last_save = time.perf_counter()
        self.saves = 0

    def load(self):
        """The saved ``(arrays and scalars, verlet, where)`` if the file exists and matches, else None."""
        if not self.path.exists():
            return None
        try:
            with np.load(self.path, allow_pickle=False) as data:
                key = json.loads(str(data["key"]))
                if key != self.key:
                    differ = sorted(k for k in set(key) | set(self.key) if key.get(k) != self.key.get(k))
                    logger.warning("ignoring the checkpoint %s: it is of another run (%s differ)", self.path,
                                   ", ".join(differ))
                    return None
                where = json.loads(str(data["where"]))
                fields = {name: np.array(data[name]) for name in _ARRAYS}
                fields.update({name: data[name].item() for name in _SCALARS})
                n_verlet = int(data["n_verlet"])
                verlet = tuple(np.array(data[f"verlet_{i}"]) for i in range(n_verlet)) if n_verlet else None
        except (OSError, ValueError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as exc:
            logger.warning("ignoring the checkpoint %s: it cannot be read (%s)", self.path, exc)
            return None
        return fields, verlet, where

    def due(self) -> bool:
        """True when ``every`` seconds have passed since the last save (or the start)."""
        return time.perf_counter() - self.last_save >= self.every

    def save(self, state, where: dict) -> None:
        """Write the state of a FIRE stage between two kernel calls, and where the protocol is."""
        arrays = {name: getattr(state, name) for name in _ARRAYS}
        arrays.update({name: np.asarray(getattr(state, name)) for name in _SCALARS})
        verlet = state.verlet if state.verlet is not None else ()
        arrays.update({f"verlet_{i}": a for i, a in enumerate(verlet)})
        buffer = io.BytesIO()
        np.savez(buffer, key=np.asarray(json.dumps(self.key, sort_keys=True)),
                 where=np.asarray(json.dumps(where, sort_keys=True)), n_verlet=np.asarray(len(verlet)), **arrays)
        with atomic_path(self.path) as tmp:
            Path(tmp).write_bytes(buffer.getvalue())
        self.last_save = time.perf_counter()
        self.saves += 1
        logger.debug("checkpoint %s: FIRE step %d (%s)", self.path, state.fire_steps, where)

    def remove(self) -> None:
        """Delete the file (once the packing it led to is stored)."""
        self.path.unlink(missing_ok=True)


def checkpoint_path(path):
    """The resume file of a packing file: ``path`` + ``.resume``.

    Examples
    --------
    >>> str(checkpoint_path("results/x/packing_p1e-06_000.npz"))
    'results/x/packing_p1e-06_000.npz.resume'
    """
    return Path(f"{path}.resume")

