"""Jammed packings of soft disks (paper sec. II and the numerics of sec. III).

The :class:`Packing` record is the currency of the whole package: every
reader, maker and solver takes or returns one. Fields that a file made
elsewhere does not carry are ``None`` until :func:`describe_packing`
recomputes them from positions and radii.
"""

from __future__ import annotations

import dataclasses
import logging

import numpy as np

logger = logging.getLogger(__name__)


@dataclasses.dataclass
class Packing:
    """A periodic packing of disks in a square box of side ``box_length``.

    Attributes
    ----------
    position : (N, 2) float64 array
        Disk centres, wrapped into ``[0, box_length)``.
    radius : (N,) float64 array
        Disk radii (positive).
    box_length : float
        Side L of the periodic square box (area Omega = L**2).
    pressure, phi : float or None
        Pressure p (virial, units of k) and packing fraction.
    contacts : (M, 2) int64 array or None
        Pairs i < j with overlap delta_ij > 0 among the non-rattlers.
    rattler : (N,) bool array or None
        True for particles removed by iterative rattler removal (< 3 contacts).
    seed : int or None
        Seed the packing was made from (None for imported packings).
    n_iterations : int or None
        FIRE steps used to make it.
    residual : float or None
        max |F_i| / mean contact force over non-rattlers.
    meta : dict
        Anything else recorded (size distribution, target pressure, ...);
        written as netCDF attributes.
    """

    position: np.ndarray
    radius: np.ndarray
    box_length: float
    pressure: float | None = None
    phi: float | None = None
    contacts: np.ndarray | None = None
    rattler: np.ndarray | None = None
    seed: int | None = None
    n_iterations: int | None = None
    residual: float | None = None
    meta: dict = dataclasses.field(default_factory=dict)

    @property
    def n_particles(self) -> int:
        """Number of disks N, rattlers included."""
        return int(self.radius.shape[0])
