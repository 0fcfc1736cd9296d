"""LPPR — largest possible potential energy restriction (paper §II.C), as pure functions.

On overload the robot controller pulls the reference toward the actual pose, per DOF:
ε = min(1, (f^Lmt / |f|)²)  (eq. 7) and x_d' = ε∘x_d + (1 − ε)∘x  (eq. 5).
With unchanged stiffness the new spring force is f' = ε f = (f^Lmt)²/f, inside the limit,
and the largest possible potential energy ½ k^Lmt e² shrinks by ε²  (eq. 6).
"""

from __future__ import annotations

import numpy as np


def reduction_factor(wrench: np.ndarray, force_limit: np.ndarray) -> np.ndarray:
    """ε of eq. (7), shape like ``wrench``: 1 where |f| ≤ f^Lmt, (f^Lmt/f)² beyond."""
    wrench = np.abs(np.asarray(wrench, dtype=float))
    force_limit = np.asarray(force_limit, dtype=float)
    over = wrench > force_limit
    safe = np.where(over, wrench, 1.0)  # only overloaded DOFs are divided (no 0/0, no overflow)
    return np.where(over, (force_limit / safe) ** 2, 1.0)  # eq. (7)


def apply_reduction(reference: np.ndarray, pose: np.ndarray, epsilon: np.ndarray) -> np.ndarray:
    """x_d' = ε∘x_d + (1 − ε)∘x, eq. (5)."""
    reference, pose, epsilon = (np.asarray(v, dtype=float) for v in (reference, pose, epsilon))
    return epsilon * reference + (1.0 - epsilon) * pose  # eq. (5)


def lppr(reference: np.ndarray, pose: np.ndarray, wrench: np.ndarray, force_limit: np.ndarray):
    """One LPPR action: (new reference (3,), ε (3,), active?)."""
    epsilon = reduction_factor(wrench, force_limit)
    return apply_reduction(reference, pose, epsilon), epsilon, bool(np.any(epsilon < 1.0))


def max_potential_energy(deviation: np.ndarray, stiffness_limit: np.ndarray) -> np.ndarray:
    """max(p) = ½ k^Lmt e² per DOF, eq. (6)."""
    deviation = np.asarray(deviation, dtype=float)
    return 0.5 * np.asarray(stiffness_limit, dtype=float) * deviation**2  # eq. (6)
