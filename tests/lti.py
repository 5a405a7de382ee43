"""Random stable LTI systems for controller tests (x_{t+1} = A x_t + B u_t, y_t = C x_t + D u_t)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TERMS = {"Q": 1e2, "R": 1.0, "S": 1.0, "F": 0.1, "P": 0.1}
"""Moderate eq. (14) terms for closed-loop tests on these systems (tracking outweighs effort)."""


@dataclass(frozen=True)
class LTI:
    """A discrete-time LTI system; ``A`` [h,h], ``B`` [h,m], ``C`` [c,h], ``D`` [c,m]."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    h: int = field(init=False)
    m: int = field(init=False)
    c: int = field(init=False)

    def __post_init__(self) -> None:
        (h, m), c = self.B.shape, self.C.shape[0]
        if self.A.shape != (h, h) or self.C.shape != (c, h) or self.D.shape != (c, m):
            raise ValueError(
                f"LTI: A {self.A.shape}, B {self.B.shape}, C {self.C.shape} and D "
                f"{self.D.shape} are not [h,h], [h,m], [c,h] and [c,m]"
            )
        object.__setattr__(self, "h", h)
        object.__setattr__(self, "m", m)
        object.__setattr__(self, "c", c)

    def simulate(
        self, u: np.ndarray, x0: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Outputs y [T, c] for inputs u [T, m] from x0 [h] (zeros); also the final state."""
        x = np.zeros(self.h) if x0 is None else np.array(x0, dtype=float)
        y = np.empty((u.shape[0], self.c))
        for t, ut in enumerate(u):
            y[t] = self.C @ x + self.D @ ut
            x = self.A @ x + self.B @ ut
        return y, x

    def dc_gain(self) -> np.ndarray:
        """Steady-state gain [c, m]: y = G u for constant u."""
        return self.C @ np.linalg.solve(np.eye(self.h) - self.A, self.B) + self.D


def random_lti(
    h: int, m: int, c: int, seed: int, *, direct: bool = False, radius: float = 0.9
) -> LTI:
    """A random stable system: eigenvalues of A inside ``radius``; D = 0 unless ``direct``."""
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((h, h))
    A *= radius / max(abs(np.linalg.eigvals(A)))
    B = rng.standard_normal((h, m))
    C = rng.standard_normal((c, h))
    D = rng.standard_normal((c, m)) if direct else np.zeros((c, m))
    return LTI(A, B, C, D)


def integrating_lti(h: int, m: int, c: int, seed: int, *, radius: float = 0.8) -> LTI:
    """A plant like the arm: y is the integral (dt = 1) of a stable filter of u, so y holds
    still at zero input and a constant setpoint needs zero input in steady state.

    State [x_f (h-c), y (c)]: x_f' = A_f x_f + B_f u, y' = y + C_f x_f + D_f u.
    """
    rng = np.random.default_rng(seed)
    hf = h - c
    A_f = rng.standard_normal((hf, hf))
    A_f *= radius / max(abs(np.linalg.eigvals(A_f)))
    B_f = rng.standard_normal((hf, m))
    C_f = rng.standard_normal((c, hf)) * 0.3
    D_f = rng.standard_normal((c, m)) * 0.3
    A = np.block([[A_f, np.zeros((hf, c))], [C_f, np.eye(c)]])
    B = np.vstack([B_f, D_f])
    C = np.hstack([np.zeros((c, hf)), np.eye(c)])
    return LTI(A, B, C, np.zeros((c, m)))
