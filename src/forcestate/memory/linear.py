"""Joint linear-memory model over several tests (Eqs. 4-6 of the paper).

F_T = k1 x + b1 x' + kappa q + offset_i,  q' + p q = x',  fitted jointly over all
test records: (k1, b1, kappa, offsets) linear, p by separable least squares on
log p, the memory state q computed from each record's estimated velocity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import optimize

from forcestate.forcemap import transmitted_force
from forcestate.terms import linear_memory_state


@dataclass(frozen=True)
class LinearMemoryModel:
    """Joint linear-memory fit over all tests: F_T = k1 x + b1 x' + kappa q, q' + p q = x'.

    Attributes
    ----------
    k1 : float
        Spring [N/m].
    b1 : float
        Damper [N s/m].
    kappa : float
        Memory stiffness [N/m].
    p : float
        Inverse time constant of the memory state [1/s].
    stderr : dict of str to float
        Standard errors of k1, b1, kappa, p (inflated by the tests' HAC factors).
    residual_ratio : tuple of float
        Per test: RMS residual of the joint model over that of the test's own plane.
    rms_residual : tuple of float
        Per test: RMS residual of the joint model [N].
    """

    k1: float
    b1: float
    kappa: float
    p: float
    stderr: dict = field(default_factory=dict)
    residual_ratio: tuple = ()
    rms_residual: tuple = ()

    def effective(self, frequency_hz) -> tuple:
        """Steady-state (k_eff [N/m], b_eff [N s/m]) at the given frequencies [Hz]."""
        w2 = (2.0 * np.pi * np.asarray(frequency_hz, float)) ** 2
        k = self.k1 + self.kappa * w2 / (w2 + self.p**2)
        b = self.b1 + self.kappa * self.p / (w2 + self.p**2)
        return k, b

    def to_dict(self) -> dict:
        return {
            "k1": self.k1,
            "b1": self.b1,
            "kappa": self.kappa,
            "p": self.p,
            "units": {"k1": "N/m", "b1": "N s/m", "kappa": "N/m", "p": "1/s"},
            "stderr": dict(self.stderr),
            "residual_ratio": list(self.residual_ratio),
            "rms_residual": list(self.rms_residual),
        }


def _memory_design(prepared_list, p: float) -> list:
    out = []
    for prep in prepared_list:
        q = linear_memory_state(prep.velocity, p, prep.recording.sample_rate)
        u = prep.used
        out.append(np.column_stack([prep.displacement[u], prep.velocity[u], q[u]]))
    return out


def _joint_solve(designs, targets, weights) -> tuple:
    n_tests = len(designs)
    blocks = []
    for i, (design, w) in enumerate(zip(designs, weights, strict=True)):
        offsets = np.zeros((design.shape[0], n_tests))
        offsets[:, i] = 1.0
        blocks.append(np.sqrt(w) * np.hstack([design, offsets]))
    matrix = np.vstack(blocks)
    rhs = np.concatenate([np.sqrt(w) * t for t, w in zip(targets, weights, strict=True)])
    scale = np.sqrt(np.mean(matrix**2, axis=0))
    scale[scale == 0] = 1.0
    coef = np.linalg.lstsq(matrix / scale, rhs, rcond=None)[0] / scale
    residual = rhs - matrix @ coef
    return coef, residual, matrix


def fit_linear_memory(prepared_list, masses, plane_residual_rms, frequencies) -> tuple:
    """Joint fit of (k1, b1, kappa, p) with p by separable least squares on log p.

    Returns
    -------
    model : LinearMemoryModel
    coef : ndarray
        (k1, b1, kappa, offsets...).
    """
    targets = [
        transmitted_force(prep.recording.force, prep.acceleration, m)[prep.used]
        for prep, m in zip(prepared_list, masses, strict=True)
    ]
    weights = [1.0 / max(r, 1e-300) ** 2 for r in plane_residual_rms]
    omegas = 2.0 * np.pi * np.asarray(frequencies, float)

    def cost(log_p):
        _, residual, _ = _joint_solve(
            _memory_design(prepared_list, np.exp(log_p)), targets, weights
        )
        return float(residual @ residual)

    grid = np.linspace(np.log(omegas.min() / 30.0), np.log(omegas.max() * 30.0), 41)
    costs = [cost(g) for g in grid]
    best = int(np.argmin(costs))
    lo, hi = grid[max(best - 1, 0)], grid[min(best + 1, grid.size - 1)]
    result = optimize.minimize_scalar(
        cost, bounds=(lo, hi), method="bounded", options={"xatol": 1e-7}
    )
    p = float(np.exp(result.x))
    designs = _memory_design(prepared_list, p)
    coef, residual, matrix = _joint_solve(designs, targets, weights)
    # Gauss-Newton covariance of (k1, b1, kappa, p) with the offsets, numerical d/dp
    step = 1e-4 * p
    designs_plus = _memory_design(prepared_list, p + step)
    dq = np.concatenate(
        [
            np.sqrt(w) * (dp[:, 2] - d[:, 2]) / step * coef[2]
            for d, dp, w in zip(designs, designs_plus, weights, strict=True)
        ]
    )
    jac = np.column_stack([matrix, dq])
    dof = max(residual.size - jac.shape[1], 1)
    sigma2 = float(residual @ residual) / dof
    cov = sigma2 * np.linalg.pinv(jac.T @ jac)
    ratios, rms = [], []
    start = 0
    for design, target, r_plane, i in zip(
        designs, targets, plane_residual_rms, range(len(designs)), strict=True
    ):
        prediction = design @ coef[:3] + coef[3 + i]
        test_rms = float(np.sqrt(np.mean((target - prediction) ** 2)))
        rms.append(test_rms)
        ratios.append(test_rms / r_plane if r_plane > 0 else float("nan"))
        start += design.shape[0]
    n_lin = 3 + len(designs)
    errors = np.sqrt(np.abs(np.diag(cov)))
    stderr = {
        "k1": float(errors[0]),
        "b1": float(errors[1]),
        "kappa": float(errors[2]),
        "p": float(errors[n_lin]),
    }
    model = LinearMemoryModel(
        float(coef[0]), float(coef[1]), float(coef[2]), p, stderr, tuple(ratios), tuple(rms)
    )
    return model, coef


def model_planes(prepared_list, masses, model: LinearMemoryModel, coef) -> list:
    """The plane (k_eff, b_eff) of the joint model's predicted F_T on each record."""
    planes = []
    for i, (prep, design) in enumerate(
        zip(prepared_list, _memory_design(prepared_list, model.p), strict=True)
    ):
        prediction = design @ coef[:3] + coef[3 + i]
        u = prep.used
        x, v = prep.displacement[u], prep.velocity[u]
        columns = np.column_stack([x, v, np.ones_like(x)])
        planes.append(np.linalg.lstsq(columns, prediction, rcond=None)[0][:2])
    return planes


@dataclass(frozen=True)
class JointMass:
    """One mass fitted jointly over all test records.

    Attributes
    ----------
    mass : float
        M [kg].
    stderr : float
        Its HAC standard error [kg].
    inertia_ratio : tuple of float
        Per test: RMS inertial force M a over RMS applied force (how much each test
        tells about the mass).
    """

    mass: float
    stderr: float
    inertia_ratio: tuple

    def to_dict(self) -> dict:
        return {
            "value": self.mass,
            "stderr": self.stderr,
            "unit": "kg",
            "inertia_ratio": list(self.inertia_ratio),
        }


def fit_joint_mass(prepared_list) -> JointMass:
    """Fit F = M a + k_i x + b_i x' + c_i with one M over all records (own plane per test).

    Each record is weighted by the inverse residual variance of its own fit with a
    per-test mass, so a noisy record does not dominate; the standard error is the
    HAC (Newey-West) one of the stacked weighted regression.
    """
    from forcestate.memory.stats import fit_plane, hac_covariance

    n_tests = len(prepared_list)
    blocks, rhs, residual_rms = [], [], []
    for i, prep in enumerate(prepared_list):
        u = prep.used
        x, v, a = prep.displacement[u], prep.velocity[u], prep.acceleration[u]
        force = prep.recording.force[u]
        own = np.column_stack([x, v, np.ones_like(x), a])
        _, residual, _, _ = fit_plane(own, force)
        sigma = max(float(np.sqrt(np.mean(residual**2))), 1e-300)
        residual_rms.append(sigma)
        block = np.zeros((x.size, 1 + 3 * n_tests))
        block[:, 0] = a
        block[:, 1 + 3 * i : 4 + 3 * i] = own[:, :3]
        blocks.append(block / sigma)
        rhs.append(force / sigma)
    matrix, target = np.vstack(blocks), np.concatenate(rhs)
    scale = np.sqrt(np.mean(matrix**2, axis=0))
    scale[scale == 0] = 1.0
    coef = np.linalg.lstsq(matrix / scale, target, rcond=None)[0] / scale
    cov, _ = hac_covariance(matrix / scale, target - matrix @ coef)
    mass = float(coef[0])
    stderr = float(np.sqrt(abs(cov[0, 0])) / scale[0])
    ratios = tuple(
        float(
            abs(mass)
            * np.sqrt(np.mean(prep.acceleration[prep.used] ** 2))
            / max(np.sqrt(np.mean(prep.recording.force[prep.used] ** 2)), 1e-300)
        )
        for prep in prepared_list
    )
    return JointMass(mass, stderr, ratios)
