"""An integrator written apart from :mod:`forcestate.simulate`, for the selection battery.

The joint M x'' = F(t) - F_T(x, x', q) is integrated with scipy ``solve_ivp`` (LSODA,
rtol 1e-10; Radau for a slip phase where LSODA fails), every force formula written
here again (not taken from :mod:`forcestate.terms`).  Friction is handled as a hybrid
system: a slip phase
integrates with the slip direction fixed until x' = 0 (a terminal event); there the
joint slips on if the non-friction force exceeds the static level
f_f + f_s + g |x|, and otherwise sticks (x fixed, x'' = 0) until it does, the
breakaway time found by ``brentq`` on the known applied force.  A memory state
q' = x' - p q carries the force kappa q.
"""

from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

RTOL, ATOL_SCALE = 1e-10, 1e-12


def forcing(frequency, amplitude, cycles):
    """F(t) = A sin(pi t / T) sin(2 pi f t) with T = cycles / f (the modulated sine)."""
    duration = cycles / frequency

    def force(t):
        return amplitude * np.sin(np.pi * t / duration) * np.sin(2 * np.pi * frequency * t)

    return force, duration


def smooth_force(joint, x, v):
    """Every term of ``joint`` except friction [N]."""
    out = joint.get("preload", 0.0) + 0.0 * x
    for n in range(1, 6):
        out = out + joint.get(f"k{n}", 0.0) * x**n + joint.get(f"b{n}", 0.0) * v**n
    if "k_db" in joint or "b_db" in joint:
        half = joint["x_db"]
        outside = np.abs(x) > half
        out = out + joint.get("k_db", 0.0) * np.where(outside, x - np.sign(x) * half, 0.0)
        out = out + joint.get("b_db", 0.0) * np.where(outside, v, 0.0)
    return out


def friction_level(joint, x, v):
    """Friction magnitude at slip speed |v| (f_f + f_s exp(-(v/v_s)^2) + g |x|) [N]."""
    level = joint.get("f_f", 0.0) + joint.get("g", 0.0) * np.abs(x)
    if "f_s" in joint:
        level = level + joint["f_s"] * np.exp(-((v / joint["v_s"]) ** 2))
    return level


def has_friction(joint) -> bool:
    return any(name in joint for name in ("f_f", "g", "f_s"))


def simulate_joint(joint, mass, frequency, amplitude, cycles, sample_rate):
    """Sampled true response: dict of t, force, displacement, velocity, acceleration."""
    force, duration = forcing(frequency, amplitude, cycles)
    t = np.arange(round(duration * sample_rate)) / sample_rate
    memory = "kappa" in joint
    scale_x = amplitude / max(joint.get("k1", 0.0) + joint.get("k_db", 0.0), 1.0)
    atol = ATOL_SCALE * np.array(
        [scale_x, scale_x * 2 * np.pi * frequency, scale_x][: 3 if memory else 2]
    )

    def slip_rhs(direction):
        def rhs(time, y):
            x, v = y[0], y[1]
            total = smooth_force(joint, x, v)
            if memory:
                total = total + joint["kappa"] * y[2]
            total = total + direction * friction_level(joint, x, v)
            acc = (force(time) - total) / mass
            return [v, acc, v - joint["p"] * y[2]] if memory else [v, acc]

        return rhs

    def stopping(direction):
        def stopped(time, y):
            return y[1]

        stopped.terminal = True
        stopped.direction = -direction  # the slip's velocity returning to zero
        return stopped

    pieces, time, state, direction = [], 0.0, np.zeros(3 if memory else 2), 0.0
    while time < t[-1]:
        if has_friction(joint) and direction == 0.0:  # at rest: stick until breakaway
            x = state[0]

            def excess(tt, x=x):
                return abs(force(tt) - smooth_force(joint, x, 0.0)) - friction_level(joint, x, 0.0)

            grid = np.linspace(time, t[-1], max(int((t[-1] - time) * sample_rate * 4), 2))
            values = excess(grid)
            over = np.flatnonzero(values > 0)
            if over.size == 0:
                pieces.append(("stick", time, t[-1] + 1, state.copy()))
                break
            k = int(over[0])
            start = grid[k] if k == 0 else brentq(excess, grid[k - 1], grid[k], xtol=1e-14)
            pieces.append(("stick", time, start, state.copy()))
            time = start + 1e-12
            direction = float(np.sign(force(time) - smooth_force(joint, x, 0.0)))
        if not has_friction(joint):
            direction = 1.0
        for method in ("LSODA", "Radau"):  # Radau where LSODA gives up (a stiff joint)
            sol = solve_ivp(
                slip_rhs(direction if has_friction(joint) else 0.0),
                (time, t[-1]),
                state,
                method=method,
                rtol=RTOL,
                atol=atol,
                dense_output=True,
                events=stopping(direction) if has_friction(joint) else None,
            )
            if sol.status != -1:
                break
        pieces.append(("slip", time, sol.t[-1], sol.sol, direction))
        time, state = float(sol.t[-1]), sol.y[:, -1].copy()
        if has_friction(joint):
            state[1] = 0.0
            direction = 0.0
            # slip on at once when the net force already exceeds the static level
            net = force(time) - smooth_force(joint, state[0], 0.0)
            if memory:
                net -= joint["kappa"] * state[2]
            if abs(net) > friction_level(joint, state[0], 0.0):
                direction = float(np.sign(net))
                time += 1e-12
        if sol.status == -1:
            raise RuntimeError(sol.message)
    x, v = np.zeros(t.size), np.zeros(t.size)
    q = np.zeros(t.size)
    stuck = np.zeros(t.size, bool)
    for piece in pieces:
        member = (t >= piece[1]) & (t <= piece[2])
        if not member.any():
            continue
        if piece[0] == "stick":
            x[member], v[member], stuck[member] = piece[3][0], 0.0, True
            if memory:
                q[member] = piece[3][2] * np.exp(-joint["p"] * (t[member] - piece[1]))
        else:
            y = piece[3](t[member])
            x[member], v[member] = y[0], y[1]
            if memory:
                q[member] = y[2]
    applied = force(t)
    total = smooth_force(joint, x, v) + (joint["kappa"] * q if memory else 0.0)
    friction = np.sign(v) * friction_level(joint, x, v)
    acceleration = np.where(stuck, 0.0, (applied - total - friction) / mass)
    return {
        "t": t,
        "force": applied,
        "displacement": x,
        "velocity": v,
        "acceleration": acceleration,
    }


def noisy(channels, level, rng):
    """Force, acceleration and displacement with white noise of ``level`` x their RMS."""
    out = {}
    for name in ("force", "acceleration", "displacement"):
        values = channels[name]
        rms = float(np.sqrt(np.mean(values**2)))
        out[name] = values + level * rms * rng.standard_normal(values.size) if level else values
    return out
