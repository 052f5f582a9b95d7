"""Same-machine peer: the walker NEAT+Q episode loop in NumPy, one network at a time.

This is the code a user without neatq_jax would write from the thesis listing
(SPEC §3, §4, §6): per 5 ms step, a relaxation forward pass on a dense weight
matrix, ε-greedy choice, the thesis' backprop TD rule, one RK4 step of the reduced
3 × 3 walker dynamics (``np.linalg.solve`` on M(θ)), the heel-strike guard and the
plastic impact. Scalars use ``math``, vectors ``numpy``; float64 throughout. It
computes what one lane of ``neatq_jax.neatq.run_generation`` computes (the
agreement is checked in ``tests/test_bench.py``); only the random streams differ.

    python benchmarks/numpy_walker_peer.py --seconds 10
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

# --- walker constants (SPEC §6, Table 7.1 lumped) ---------------------------------
MB = 73.0
M_T, M_TH, M_SH = 0.4346, 0.1416, 0.0433
L_T, L_TH, L_SH = 0.5319, 0.4222, 0.4340
D_T, D_TH, D_SH = 0.4486, 0.4095, 0.4459
M1 = (M_TH + M_SH) * MB
M3 = M_T * MB
L1 = L_TH + L_SH
L3 = L_T
D1 = (M_TH * (D_TH * L_TH + L_SH) + M_SH * D_SH * L_SH) / (L1 * (M_TH + M_SH))
D3 = D_T
G = 9.81
TAU, T3MAX, T2MAX = 0.05, 200.0, 30.0
DT = 0.005
MAX_STEPS = 6000  # 30 s
ACTIONS = np.array([[-1, 0], [-1, 1], [0, 0], [0, 1], [1, 0], [1, 1]], float)
OBS_LO = np.array([math.pi / 4, 7 * math.pi / 6, math.pi / 3, -5, -10, -1, -200, -30])
OBS_HI = np.array(
    [3 * math.pi / 4, 11 * math.pi / 6, 2 * math.pi / 3, 1, 10, 1, 200, 30]
)
SIN45 = math.sin(math.pi / 4)

# --- NEAT+Q constants (walker listing) ----------------------------------------------
N_IN, N_OUT = 8, 6
OUT0 = N_IN + 1  # slots: inputs, bias, outputs, hidden
EPSILON, GAMMA, C_OUT, LR, ALPHA0, ANNEAL = 0.05, 0.9, 10.0, 0.002, 0.9, 100


def deriv(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Derivative of [θ1, θ2, θ3, θ̇1, θ̇2, θ̇3, T3, T2] (reduced Lagrangian form)."""
    th1, th2, th3, w1, w2, w3, t3, t2 = x
    k12 = M1 * (1 - D1) * L1 * L1
    k13 = M3 * D3 * L3 * L1
    c12, s12 = math.cos(th1 - th2), math.sin(th1 - th2)
    c13, s13 = math.cos(th1 - th3), math.sin(th1 - th3)
    mass = np.array(
        [
            [L1 * L1 * (M1 * D1 * D1 + M1 + M3), k12 * c12, k13 * c13],
            [k12 * c12, M1 * ((1 - D1) * L1) ** 2, 0.0],
            [k13 * c13, 0.0, M3 * (D3 * L3) ** 2],
        ]
    )
    rhs = np.array(
        [
            -(k12 * s12 * w2**2 + k13 * s13 * w3**2)
            - G * math.cos(th1) * L1 * (M1 * D1 + M1 + M3),
            t2 + k12 * s12 * w1**2 - G * math.cos(th2) * M1 * (1 - D1) * L1,
            t3 + k13 * s13 * w1**2 - G * math.cos(th3) * M3 * D3 * L3,
        ]
    )
    acc = np.linalg.solve(mass, rhs)
    dtorque = (u * np.array([T3MAX, T2MAX]) - x[6:8]) / TAU
    return np.concatenate([x[3:6], acc, dtorque])


def rk4(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """One RK4 step of DT with the activation held."""
    k1 = deriv(x, u)
    k2 = deriv(x + 0.5 * DT * k1, u)
    k3 = deriv(x + 0.5 * DT * k2, u)
    k4 = deriv(x + DT * k3, u)
    return x + DT * (k1 + 2 * k2 + 2 * k3 + k4) / 6


def foot_height(x: np.ndarray) -> float:
    """Swing-foot height L1 (sin θ1 + sin θ2)."""
    return L1 * (math.sin(x[0]) + math.sin(x[1]))


def impact(x: np.ndarray) -> np.ndarray:
    """Plastic impact about the swing foot, then the leg swap (SPEC §6)."""
    n1, n2, n3 = (np.array([-math.sin(a), math.cos(a)]) for a in x[:3])
    z = np.zeros(2)
    a2, a3 = (1 - D1) * L1, D3 * L3
    # COM velocity Jacobians [body, xy, θ̇]: old stance foot pinned / old swing pinned.
    j_old = np.array(
        [
            np.stack([D1 * L1 * n1, z, z], 1),
            np.stack([L1 * n1, a2 * n2, z], 1),
            np.stack([L1 * n1, z, a3 * n3], 1),
        ]
    )
    j_new = np.array(
        [
            np.stack([-a2 * n1, -L1 * n2, z], 1),
            np.stack([z, -D1 * L1 * n2, z], 1),
            np.stack([z, -L1 * n2, a3 * n3], 1),
        ]
    )
    m = np.array([M1, M1, M3])
    a = np.einsum("kdi,k,kdj->ij", j_new, m, j_new)
    b = np.einsum("kdi,k,kdj->ij", j_new, m, j_old)
    w = np.linalg.solve(a, b @ x[3:6])
    return np.array(
        [x[1] - math.pi, x[0] + math.pi, x[2], w[1], w[0], w[2], x[6], x[7]]
    )


def observe(x: np.ndarray) -> np.ndarray:
    """Network inputs: the state clipped to the SPEC §6 bounds, scaled to [−1, 1]."""
    return (np.clip(x, OBS_LO, OBS_HI) - OBS_LO) / (OBS_HI - OBS_LO) * 2 - 1


def reset() -> dict:
    """Upright at rest."""
    x = np.array([math.pi / 2, 3 * math.pi / 2, math.pi / 2, 0, 0, 0, 0, 0], float)
    return {"x": x, "h_prev": 0.0, "cos_prev": math.cos(x[0]), "step": 0}


def step(s: dict, action: int) -> tuple[np.ndarray, dict, float, bool, bool, bool]:
    """One 5 ms step, listing order: (obs, state, reward, term, trunc, strike)."""
    x = rk4(s["x"], ACTIONS[action])
    reward = (math.cos(x[0]) - s["cos_prev"]) * math.sin(x[2])
    h = foot_height(x)
    strike = (
        s["h_prev"] > 0
        and h <= 0
        and x[4] < 0
        and x[0] < math.pi / 2
        and x[1] - math.pi > math.pi / 2
    )
    if strike:
        x = impact(x)
    n = s["step"] + 1
    term = math.sin(x[0]) < SIN45 or math.sin(x[2]) < SIN45 or math.sin(x[1]) > 0
    trunc = n >= MAX_STEPS and not term
    new = {"x": x, "h_prev": foot_height(x), "cos_prev": math.cos(x[0]), "step": n}
    return observe(x), new, reward, term, trunc, strike


def relax(
    w: np.ndarray, is_unit: np.ndarray, inputs: np.ndarray, cap: int
) -> np.ndarray:
    """Relaxation forward pass: iterate y_j = σ(Σ_i y_i w_ij) until |Δy| < 1e-3."""
    y = np.where(is_unit, 0.5, 0.0)
    y[:N_IN] = inputs
    y[N_IN] = 1.0
    for _ in range(cap):
        y_new = np.where(is_unit, 1 / (1 + np.exp(-(y @ w))), y)
        done = np.max(np.abs(y_new - y)) < 1e-3
        y = y_new
        if done:
            break
    return y


def backprop(
    w: np.ndarray,
    mask: np.ndarray,
    y_old: np.ndarray,
    out_slot: int,
    delta: float,
    n_hidden: int,
) -> np.ndarray:
    """The thesis' backprop rule (listing ``backpropagation``) on enabled links."""
    d = np.zeros(len(y_old))
    d[out_slot] = delta
    w_prop = w.copy()
    w_prop[out_slot, out_slot] = 1.0
    for _ in range(n_hidden + 1):
        d = w_prop @ d
    grad = np.outer(y_old, d * y_old * (1 - y_old))
    return np.where(mask, w + LR * grad, w)


def episode(
    w: np.ndarray,
    mask: np.ndarray,
    n_hidden: int,
    n_genes: int,
    episodes_so_far: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, float, int]:
    """One NEAT+Q episode that learns as it acts; returns (weights, return, steps)."""
    is_unit = np.zeros(len(w), bool)
    is_unit[OUT0:] = True
    e = episodes_so_far + 1  # α counts this episode, as the engine does
    alpha = ALPHA0 * (1 - e / ANNEAL) if e < ANNEAL else 0.0
    cap = 3 * n_genes
    s = reset()
    y = relax(w, is_unit, observe(s["x"]), cap)
    ret, steps = 0.0, 0
    while True:
        # Act on the outputs y of the current state, computed before the update.
        q = C_OUT * y[OUT0 : OUT0 + N_OUT]
        greedy = int(np.argmax(q))
        action = int(rng.integers(N_OUT)) if rng.random() < EPSILON else greedy
        y_old, y_a = y, y[OUT0 + action]
        obs, s, reward, term, trunc, _ = step(s, action)
        ret += reward
        steps += 1
        # Forward pass on s' (old weights), then the TD update of (s, a, r, s').
        y = relax(w, is_unit, obs, cap)
        target = reward + (
            0.0 if term else GAMMA * C_OUT * y[OUT0 : OUT0 + N_OUT].max()
        )
        delta = alpha * (target / C_OUT - y_a)
        w = backprop(w, mask, y_old, OUT0 + action, delta, n_hidden)
        if term or trunc:
            return w, ret, steps


def initial_network(
    rng: np.random.Generator, weight_range: float = 5.0
) -> tuple[np.ndarray, np.ndarray]:
    """An initial-population network: inputs + bias fully connected to the outputs."""
    n = N_IN + 1 + N_OUT
    mask = np.zeros((n, n), bool)
    mask[: N_IN + 1, OUT0:] = True
    w = np.where(mask, rng.uniform(-weight_range / 2, weight_range / 2, (n, n)), 0.0)
    return w, mask


def measure(seconds: float, seed: int = 0) -> dict[str, float]:
    """Env-steps/s of the peer: fresh networks, ``episodes`` each, for ``seconds``."""
    rng = np.random.default_rng(seed)
    steps = episodes = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        w, mask = initial_network(rng)
        for e in range(20):  # about 20 episodes per individual, as the thesis
            w, _, n = episode(w, mask, 0, int(mask.sum()), e, rng)
            steps += n
            episodes += 1
            if time.perf_counter() - t0 >= seconds:
                break
    elapsed = time.perf_counter() - t0
    return {
        "env_steps": steps,
        "episodes": episodes,
        "seconds": elapsed,
        "env_steps_per_s": steps / elapsed,
        "episodes_per_s": episodes / elapsed,
    }


def main() -> None:
    """Print the peer's throughput."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    args = parser.parse_args()
    r = measure(args.seconds)
    print(
        f"numpy peer: {r['env_steps']:,} env steps in {r['seconds']:.1f} s = "
        f"{r['env_steps_per_s']:,.0f} steps/s ({r['episodes']} episodes)"
    )


if __name__ == "__main__":
    main()
