"""The objective σ = γ·L + δ·V_LJ of paper eqs. (5)–(7), evaluated for many candidates at once."""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from tvflow.core import finite_real


@dataclass(frozen=True)
class ObjectiveParams:
    """Weights of the objective σ = γ·L + δ·V_LJ (paper eq. 5; defaults are the paper's).

    Attributes:
        rms_weight: γ [1/µm], weight of the RMS particle–target distance L.
        repulsion_weight: δ (dimensionless), weight of the repulsive pair term V_LJ;
            0 optimises the RMS distance only.
        critical_distance: 2d [µm], the pair distance below which V_LJ acts.
        well_depth: ε (dimensionless), the depth parameter of V_LJ.
    """

    rms_weight: float = 0.023
    repulsion_weight: float = 0.0
    critical_distance: float = 8.8
    well_depth: float = 1.0

    def __post_init__(self) -> None:
        positive = {"rms_weight", "critical_distance"}
        for f in fields(self):
            value = finite_real(
                f"ObjectiveParams.{f.name}", getattr(self, f.name), lo=0, lo_open=f.name in positive
            )
            object.__setattr__(self, f.name, value)


def rms_distance(positions: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """L of paper eq. (6) [µm]: the RMS distance of each particle to its own target.

    Args:
        positions: particle positions [µm], shape (..., N, 2).
        targets: the target of each particle (row i for particle i, i.e. already
            assigned) [µm], shape (N, 2).

    Returns:
        L [µm], shape (...).
    """
    d = np.asarray(positions, dtype=np.float64) - np.asarray(targets, dtype=np.float64)
    return np.sqrt(np.mean(np.sum(d * d, axis=-1), axis=-1))


def pair_distances(positions: np.ndarray) -> np.ndarray:
    """Distances of all pairs i < j [µm], shape (..., N (N − 1) / 2), from (..., N, 2)."""
    p = np.asarray(positions, dtype=np.float64)
    i, j = np.triu_indices(p.shape[-2], k=1)
    d = p[..., i, :] - p[..., j, :]
    return np.sqrt(np.sum(d * d, axis=-1))


def min_pair_distance(positions: np.ndarray) -> np.ndarray:
    """The smallest pair distance [µm], shape (...); +inf for fewer than two particles."""
    r = pair_distances(positions)
    if r.shape[-1] == 0:
        return np.full(r.shape[:-1], np.inf)
    return np.min(r, axis=-1)


def repulsion_energy(positions: np.ndarray, params: ObjectiveParams) -> np.ndarray:
    """V_LJ of paper eq. (7) (dimensionless), shape (...), from positions (..., N, 2) [µm].

    Σ_{i<j} 4ε[(2d/r)^12 − (2d/r)^6] over the pairs with r < 2d, else 0: purely repulsive,
    0 at r = 2d and +inf at r = 0.
    """
    r = pair_distances(positions)
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        x6 = (params.critical_distance / r) ** 6
        term = 4.0 * params.well_depth * (x6 * x6 - x6)
    # r = 0 gives inf − inf; the energy of coincident particles is +inf.
    term = np.where(r < params.critical_distance, np.where(np.isnan(term), np.inf, term), 0.0)
    return np.sum(term, axis=-1)


def objective(positions: np.ndarray, targets: np.ndarray, params: ObjectiveParams) -> np.ndarray:
    """σ = γ·L + δ·V_LJ (paper eq. 5) for every candidate outcome at once.

    Args:
        positions: particle positions [µm], shape (..., N, 2), e.g. (C, N, 2) predicted
            by `FlowModel.trajectories` for C candidate paths.
        targets: the target of each particle, already assigned [µm], shape (N, 2).
        params: the weights.

    Returns:
        σ (dimensionless), shape (...).
    """
    sigma = params.rms_weight * rms_distance(positions, targets)
    if params.repulsion_weight != 0.0:
        sigma = sigma + params.repulsion_weight * repulsion_energy(positions, params)
    return sigma
