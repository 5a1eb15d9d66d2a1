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
    stderr: dict[str, float] = field(default_factory=dict)
    residual_ratio: tuple[float, ...] = ()
    rms_residual: tuple[float, ...] = ()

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
    """One mass fitted jointly over all test records, with each test's own plane.

    Attributes
    ----------
    mass : float
        M [kg].
    stderr : float
        Its HAC standard error [kg].
    inertia_ratio : tuple of float
        Per test: RMS inertial force M a over RMS applied force (how much each test
        tells about the mass).
    planes : ndarray, shape (n_tests, 2)
        Per test (k [N/m], b [N s/m]) fitted together with the mass and the test's Coulomb
        level (not the effective plane, whose b_eff includes the friction's share).
    plane_covariance : ndarray, shape (2 n_tests, 2 n_tests)
        Joint HAC covariance of the planes stacked test by test; it includes the mass
        uncertainty, which moves every plane at once (k_eff by about -omega^2 dM).
    lags : tuple of int
        HAC bandwidth per test [samples].
    band_hz : tuple of float or None
        Per test: cut-off of the zero-phase low-pass applied to the force and every
        column, on the fitted samples, before the fit (None where none was applied) [Hz].
    """

    mass: float
    stderr: float
    inertia_ratio: tuple[float, ...]
    planes: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    plane_covariance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    lags: tuple[int, ...] = ()
    band_hz: tuple[float | None, ...] = ()

    def to_dict(self) -> dict:
        return {
            "value": self.mass,
            "stderr": self.stderr,
            "unit": "kg",
            "inertia_ratio": list(self.inertia_ratio),
            "band_hz": list(self.band_hz),
        }


FRICTION_TERM = "f_f"  # the mass fit's per-test Coulomb level F_F sign(x')


def mass_fit_samples(states) -> np.ndarray:
    """The samples the mass fit uses, shape (n_samples,), bool: identify's
    (:func:`forcestate.fit.problem.used_samples`) for a fit with the Coulomb term ``f_f``,
    the estimators' transients and every sample near zero velocity (within
    ``DEFAULT_SIGN_VELOCITY_FRACTION`` of the peak |x'| or 3 velocity noise levels, and the
    guard samples either side) left out, where a sticking joint's force is not F_F sign(x')."""
    from forcestate.fit.linear import DEFAULT_SIGN_VELOCITY_FRACTION
    from forcestate.fit.problem import used_samples

    return used_samples(
        states,
        (FRICTION_TERM,),
        sign_velocity_fraction=DEFAULT_SIGN_VELOCITY_FRACTION,
        auto=False,
    )


def band_limited(values: np.ndarray, used: np.ndarray, recording) -> tuple:
    """Zero-phase low-pass of the columns on the used samples, 10 x above the test band.

    A 4th-order Butterworth (forward-backward) at 10 x the frequency below which 99 %
    of the force power lies (:func:`forcestate.fit.problem.band_sos`, identify's); applied
    to the force and every design column alike it keeps F = M a + k x + b x' + F_F sign(x')
    + c exact and removes the state-estimate noise outside the test band, which would
    otherwise act as errors in variables on the nearly collinear columns x and a.  The rows
    outside ``used`` are set to zero first (:func:`forcestate.fit.problem.masked_band`), so
    the sticking force near zero velocity, which the model does not describe, does not
    spread into the fitted rows.

    Parameters
    ----------
    values : ndarray, shape (n_samples, n_columns)
        Force and columns.
    used : ndarray of bool, shape (n_samples,)
        Samples of the fit (:func:`mass_fit_samples`).
    recording : Recording
        The record (force [N] for the test band, fs [Hz]).

    Returns
    -------
    filtered : ndarray, shape (n_samples, n_columns)
    cutoff : float or None
        Cut-off [Hz], None when it would exceed 0.4 fs, fewer than 64 samples are used or
        a used value is not finite (the values are returned unfiltered).
    """
    from forcestate.fit.problem import band_cutoff, band_sos, masked_band

    out = np.array(values, dtype=float, copy=True)
    cutoff = band_cutoff(recording)
    if cutoff is None or np.count_nonzero(used) < 64 or not np.all(np.isfinite(out[used])):
        return out, None
    return masked_band(band_sos(recording, cutoff), out, used), cutoff


def fit_joint_mass(prepared_list, *, band: bool = True) -> JointMass:
    """Fit F = M a + k_i x + b_i x' + F_i sign(x') + c_i with one M over all records.

    Each test has its own plane and Coulomb level F_i (zero on a joint without friction):
    left out, a friction force's harmonics, which the response's acceleration shares, bias
    M (on noise-free records of k1 = 1e5 N/m, b1 = 20 N s/m, F_F = 5 N and M = 0.9 kg at 3,
    10 and 30 Hz the plane alone gave 1.30, 0.97 and 0.17 kg, low-passed 11.8, 1.01 and
    0.20 kg).  The fit reads the samples away from zero velocity
    (``prepared.mass_used``, :func:`mass_fit_samples`).  Each record is weighted by the
    inverse residual variance of its own fit with a per-test mass, so a noisy record does
    not dominate.  With ``band`` the force and every column are low-passed alike on those
    samples (:func:`band_limited`).  The covariance is the Newey-West one of the stacked
    weighted regression, the score autocovariance summed within each record.

    Parameters
    ----------
    prepared_list : sequence
        Records with estimated states (``displacement``, ``velocity``,
        ``acceleration``, ``used``, ``mass_used``, ``recording``).
    band : bool
        Low-pass the force and the columns above the test band first.

    Returns
    -------
    JointMass
    """
    from forcestate.errors import InputError
    from forcestate.memory.stats import fit_plane, hac_covariance_blocks
    from forcestate.terms import StateData, design_matrix

    n_tests = len(prepared_list)
    width = 4  # k_i, b_i, c_i, F_i per test
    blocks, rhs, sizes, cutoffs = [], [], [], []
    for i, prep in enumerate(prepared_list):
        u = prep.mass_used
        rec = prep.recording
        if np.count_nonzero(u) < 32:
            raise InputError(
                "fewer than 32 samples away from zero velocity for the mass fit; "
                "give the mass with --mass",
                source=rec.source,
            )
        sign = design_matrix(
            (FRICTION_TERM,), StateData(displacement=prep.displacement, velocity=prep.velocity)
        )[:, 0]
        values = np.column_stack(
            [
                rec.force,
                prep.displacement,
                prep.velocity,
                np.ones(u.size),
                sign,
                prep.acceleration,
            ]
        )
        if band:
            values, cutoff = band_limited(values, u, rec)
        else:
            cutoff = None
        cutoffs.append(cutoff)
        force, own = values[u, 0], values[u, 1:]
        _, residual, _, _ = fit_plane(own, force)
        sigma = max(float(np.sqrt(np.mean(residual**2))), 1e-300)
        block = np.zeros((force.size, 1 + width * n_tests))
        block[:, 0] = own[:, width]
        block[:, 1 + width * i : 1 + width * (i + 1)] = own[:, :width]
        blocks.append(block / sigma)
        rhs.append(force / sigma)
        sizes.append(force.size)
    matrix, target = np.vstack(blocks), np.concatenate(rhs)
    scale = np.sqrt(np.mean(matrix**2, axis=0))
    scale[scale == 0] = 1.0
    coef = np.linalg.lstsq(matrix / scale, target, rcond=None)[0] / scale
    cov, lags = hac_covariance_blocks(matrix / scale, target - matrix @ coef, sizes)
    cov = cov / np.outer(scale, scale)
    mass = float(coef[0])
    stderr = float(np.sqrt(abs(cov[0, 0])))
    index = np.array([[1 + width * i, 2 + width * i] for i in range(n_tests)]).ravel()
    ratios = tuple(
        float(
            abs(mass)
            * np.sqrt(np.mean(prep.acceleration[prep.used] ** 2))
            / max(np.sqrt(np.mean(prep.recording.force[prep.used] ** 2)), 1e-300)
        )
        for prep in prepared_list
    )
    return JointMass(
        mass,
        stderr,
        ratios,
        planes=coef[index].reshape(n_tests, 2),
        plane_covariance=cov[np.ix_(index, index)],
        lags=tuple(int(lag) for lag in lags),
        band_hz=tuple(cutoffs),
    )


def mass_sensitivity(prepared) -> np.ndarray:
    """d(k_eff, b_eff)/dM of the plane of F - M x'' on (x, x', 1) [N/m/kg, N s/m/kg]."""
    u = prepared.used
    x, v = prepared.displacement[u], prepared.velocity[u]
    columns = np.column_stack([x, v, np.ones_like(x)])
    scale = np.sqrt(np.mean(columns**2, axis=0))
    scale[scale == 0] = 1.0
    beta = np.linalg.lstsq(columns / scale, prepared.acceleration[u], rcond=None)[0] / scale
    return -beta[:2]
