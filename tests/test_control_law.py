"""The DSC against a second, plain transcription of the paper's control law (docs/model.md, section 5).

:func:`paper_law` below writes (4)-(9) and the adaptation laws (12)-(13) straight from the
paper, one environment at a time, and shares no code with :mod:`ffarm.control`: ``J0, B0, V0``
come from a symbolic Lagrangian of docs/model.md's bodies (sympy), the inverse of ``J0`` from
``np.linalg``, the basis functions from their formula. The production controller (both
backends) is set to random internal states (weights, residual estimates, filter states) and fed
random observations, so that every term of every equation is of order one, and must agree:

* at the env's sampling period, with the sampled-data scheme of docs/model.md section 6 applied
  to the transcription (the filters' held-input solution and slope, the implicit leakage, network
  1's update taken at its updated estimate) -- to round-off;
* at a tiny period, with the continuous-time right-hand sides themselves, the adaptation
  increments divided by ``dt`` against (12)-(13) -- to the scheme's O(dt) error.

The plant's equations (1) and (3) are checked the same way against the same Lagrangian (for
their whole right-hand side ``ds/dt``). ``scripts/mutate.py`` shows that deleting or flipping
the sign of any single term of these equations makes a test here fail.
"""

from __future__ import annotations

import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
from symbolic import lagrangian_model

from ffarm.control import DSCController, DSCGains, DSCOptions
from ffarm.physics import plant
from ffarm.physics.nominal import NominalModel
from ffarm.physics.plant import NOMINAL_PARAMS, TRUE_PARAMS

ROOT = Path(__file__).resolve().parents[1]
N = 40  # random states per batch (below the multithreading threshold: the serial kernel)
DT = 0.01  # s, the env's default control period
TINY_DT = 1e-9  # s: the sampled scheme's O(dt) departures from the continuous law are ~1e-7 here
VMAX = 250.0  # V
TIGHT = 1e-10  # relative to each quantity's largest magnitude in the batch: round-off only
LOOSE = 1e-6  # the same, for the continuous-time limit at TINY_DT
OPTIONS = {
    "paper": DSCOptions(),
    "conventional": DSCOptions(schedule="constant"),
    "power": DSCOptions(schedule="power", decay=2.0),
    "floor": DSCOptions(eps_floor=0.02),
    "no-nn": DSCOptions(neural=False),
}
BACKENDS = ("numpy", "numba")
# Gains with every constant distinct, so a gain taken for another one shows.
DISTINCT = DSCGains(
    k1=1.3,
    k2=2.7,
    k3=1.9,
    alpha1=3.1,
    alpha2=2.3,
    alpha3=1.7,
    beta1=0.9,
    beta2=1.4,
    beta3=0.6,
    nu1=2.9,
    nu2=1.1,
    nu3=3.7,
    mu1=1.2,
    mu2=0.7,
    mu3=1.6,
    rho1=8.0,
    rho2=0.04,
    rho3=0.07,
)


# ----------------------------------------------------------------------------------------------
# An independent model: the Lagrangian of docs/model.md section 1 (tests/symbolic.py).


@pytest.fixture(scope="module")
def nominal() -> Callable:
    return lagrangian_model(NOMINAL_PARAMS.robot)


def reduced(lagrangian: Callable, g: np.ndarray, dg: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``B0 = H*, J0 = J*, V0 = V*`` of docs/model.md section 2 (Schur complements of the base block)."""
    M, c, J = lagrangian(g, dg)
    h_bb, h_bm, h_mm = M[:3, :3], M[:3, 3:], M[3:, 3:]
    hinv_hbm = np.linalg.solve(h_bb, h_bm)
    return h_mm - h_bm.T @ hinv_hbm, J[:, 3:] - J[:, :3] @ hinv_hbm, c[3:] - h_bm.T @ np.linalg.solve(h_bb, c[:3])


# ----------------------------------------------------------------------------------------------
# The paper's control law, one environment, written as printed.


def theta(r: np.ndarray, width: float) -> np.ndarray:
    """Section 5: ``phi_j = exp(-||r - c_j|| / varpi^2)``, ``c_j = j (1, ..., 1)``, ``j = -3..3``."""
    return np.array([np.exp(-np.linalg.norm(r - j * np.ones_like(r)) / width**2) for j in range(-3, 4)])


def filter_gain(rho: float, t: float, o: DSCOptions) -> float:
    """``eps_i(t) = rho_i delta(t)`` (15), ``delta`` of Lemma 1 / Remark 1, floored (Remark 4)."""
    delta = {"exp": np.exp(-o.decay * t), "power": (1.0 + t) ** (-o.decay), "constant": 1.0}[o.schedule]
    return max(rho * delta, o.eps_floor)


def inverse_j0(j0: np.ndarray, v: np.ndarray, o: DSCOptions) -> np.ndarray:
    """``J0^-1 v`` of (4); near a singularity the damped least squares of docs/model.md section 5,
    ``J0^T (J0 J0^T + lambda^2 I)^-1 v`` with ``lambda^2 = max_damping^2 (1 - (sigma_min / threshold)^2)``."""
    sigma_min = np.linalg.svd(j0, compute_uv=False)[-1]
    if sigma_min >= o.singular_threshold:
        return np.linalg.solve(j0, v)
    lam2 = o.max_damping**2 * (1.0 - (sigma_min / o.singular_threshold) ** 2)
    return j0.T @ np.linalg.solve(j0 @ j0.T + lam2 * np.eye(2), v)


def paper_law(
    obs: dict[str, np.ndarray],
    W: np.ndarray,
    E: np.ndarray,
    qf: np.ndarray,
    tauf: np.ndarray,
    k: DSCGains,
    o: DSCOptions,
    slope: Callable[[float], float],
    lagrangian: Callable,
) -> dict:
    """(4)-(9) and the right-hand sides of (12)-(13) for one environment.

    ``W`` ``(3, 7, 2)`` and ``E`` ``(3, 2)`` are the networks' weights and residual estimates,
    ``qf``, ``tauf`` the filter states. ``slope(eps)`` is the factor turning a filter's distance
    to its input into the derivative fed forward: ``1/eps`` in (5), (8) as printed. Returns the
    errors, virtual controls and voltage, and ``dW``, ``dE``: (12)-(13)'s derivatives (zero
    without compensators). ``sigma1(Xi1)`` is (12)'s driving signal as a function of network 1's
    estimate, which enters it through (4).
    """
    m = NOMINAL_PARAMS.motor
    x, dx, xd, dxd = obs["ee_pos"], obs["ee_vel"], obs["target_pos"], obs["target_vel"]
    q, dq, ddq = obs["joint_pos"], obs["joint_vel"], obs["joint_acc"]
    tau, dtau, t = obs["torque"], obs["torque_rate"], obs["time"][0]
    b0, j0, v0 = reduced(lagrangian, np.concatenate([obs["base_pose"], q]), np.concatenate([obs["base_vel"], dq]))
    eps2, eps3 = filter_gain(k.rho2, t, o), filter_gain(k.rho3, t, o)
    inputs = (np.concatenate([q, dq]), np.concatenate([q, dq, ddq]), np.concatenate([tau, dtau, dq]))
    bases = [theta(r, o.rbf_width) for r in inputs]
    xi = [W[i].T @ bases[i] + E[i] if o.neural else np.zeros(2) for i in range(3)]

    z1 = x - xd

    def virtual(xi1: np.ndarray) -> np.ndarray:
        return inverse_j0(j0, -k.k1 * z1 + dxd - xi1, o)  # (4)

    qbar = virtual(xi[0])
    ddqf = (qbar - qf) * slope(eps2)  # (5)
    z2 = dq - qf
    y2 = qf - qbar
    s_hat = j0 @ dq + xi[0] - dxd + k.k1 * z1  # (7)
    taubar = v0 + b0 @ (-k.k2 * z2 - j0.T @ z1 + k.rho1 * j0.T @ j0 @ y2 - k.rho1 * j0.T @ s_hat - xi[1] + ddqf)  # (6)
    dtauf = (taubar - tauf) * slope(eps3)  # (8)
    z3 = tau - tauf
    y3 = tauf - taubar
    # (9)
    u = m.R / m.k_tau * tau + m.k_e * dq + m.L / m.k_tau * (-xi[2] - k.k3 * z3 - np.linalg.inv(b0).T @ z2 + dtauf)

    s = dx - dxd + k.k1 * z1  # the measured sliding variable

    def sigma1(xi1: np.ndarray) -> np.ndarray:
        return z1 + 2.0 * k.rho1 * s - 2.0 * k.rho1 * j0 @ (qf - virtual(xi1))  # (12), y2 = qf - qbar(Xi1)

    sigmas = (sigma1(xi[0]), z2, z3)
    errors = (z1, z2, z3)
    leak = [tuple(getattr(k, f"{name}{i}") for name in ("alpha", "beta", "nu", "mu")) for i in (1, 2, 3)]
    dW, dE = np.zeros_like(W), np.zeros_like(E)
    if o.neural:
        for i, ((alpha, beta, nu, mu), sigma, z) in enumerate(zip(leak, sigmas, errors)):
            dW[i] = np.outer(bases[i], sigma) / beta - alpha / beta * (z @ z) * W[i]  # (12), (13)
            dE[i] = sigma / mu - nu / mu * (z @ z) * E[i]
    return {
        "z1": z1,
        "z2": z2,
        "z3": z3,
        "y2": y2,
        "y3": y3,
        "qbar": qbar,
        "taubar": taubar,
        "u": u,
        "dW": dW,
        "dE": dE,
        "eps": np.array([eps2, eps3]),
        "bases": bases,
        "leak": leak,
        "errors": errors,
        "sigma1": sigma1,
        "xi1": xi[0],
    }


def sampled_update(
    law: dict, W: np.ndarray, E: np.ndarray, qf: np.ndarray, tauf: np.ndarray, dt: float, o: DSCOptions
) -> dict[str, np.ndarray]:
    """One sample of docs/model.md section 6 from :func:`paper_law`'s quantities: the weights,
    estimates and filter states at the next sample.

    Filters: the exact solution of (5), (8) under the held inputs. Adaptation: backward Euler in
    the leakage, ``W+ = (W + dt/beta Theta sigma^T) / (1 + dt alpha/beta ||z||^2)``; for network
    1, ``sigma1`` taken at the updated estimate ``Xi1+ = W1+^T Theta1 + eps_hat1+``, an affine
    equation solved here numerically (the controller solves it in closed form).
    """
    eps2, eps3 = law["eps"]
    W_next, E_next = W.copy(), E.copy()
    if o.neural:

        def update(i: int, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            alpha, beta, nu, mu = law["leak"][i]
            zz = law["errors"][i] @ law["errors"][i]
            w = (W[i] + dt / beta * np.outer(law["bases"][i], sigma)) / (1.0 + dt * alpha / beta * zz)
            return w, (E[i] + dt / mu * sigma) / (1.0 + dt * nu / mu * zz)

        def residual(sigma: np.ndarray) -> np.ndarray:  # affine in sigma
            w, e = update(0, sigma)
            return law["sigma1"](w.T @ law["bases"][0] + e) - sigma

        r0 = residual(np.zeros(2))
        jac = np.stack([residual(col) - r0 for col in np.eye(2)], axis=-1)
        sigma_next = np.linalg.solve(jac, -r0)
        W_next[0], E_next[0] = update(0, sigma_next)
        for i, z in ((1, law["z2"]), (2, law["z3"])):
            W_next[i], E_next[i] = update(i, z)
    return {
        "W": W_next,
        "eps_hat": E_next,
        "qf": law["qbar"] + (qf - law["qbar"]) * np.exp(-dt / eps2),  # (5) under a held input
        "tauf": law["taubar"] + (tauf - law["taubar"]) * np.exp(-dt / eps3),
    }  # (8)


# ----------------------------------------------------------------------------------------------
# Random states, and the production controller run from them.


def random_observations(
    rng: np.random.Generator, n: int, lagrangian: Callable, t_max: float = 30.0, singular: bool = False
) -> dict[str, np.ndarray]:
    """``n`` observations with every entry drawn independently (the controller must use each as given).

    ``J0`` is kept regular (``sigma_min > 2 x`` the damping threshold), or, with ``singular``,
    within the damped band (``q2`` close to 0 or pi).
    """
    rows: list[dict[str, np.ndarray]] = []
    threshold = DSCOptions().singular_threshold
    while len(rows) < n:
        o = {
            "ee_pos": rng.normal([0.0, 1.5], 0.4),
            "ee_vel": rng.normal(0.0, 0.8, 2),
            "target_pos": rng.normal([0.0, 1.6], 0.3),
            "target_vel": rng.normal(0.0, 0.5, 2),
            "target_acc": rng.normal(0.0, 0.5, 2),
            "base_pose": np.array([*rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi)]),
            "base_vel": rng.normal(0.0, 0.3, 3),
            "joint_pos": rng.uniform(-np.pi, np.pi, 2),
            "joint_vel": rng.normal(0.0, 1.0, 2),
            "joint_acc": rng.normal(0.0, 2.0, 2),
            "torque": rng.normal(0.0, 4.0, 2),
            "torque_rate": rng.normal(0.0, 10.0, 2),
            "time": rng.uniform(0.5, t_max, 1),
        }
        if singular:
            o["joint_pos"][1] = rng.choice([0.0, np.pi]) + rng.uniform(-0.03, 0.03)
        g = np.concatenate([o["base_pose"], o["joint_pos"]])
        _, j0, _ = reduced(lagrangian, g, np.zeros(5))
        sigma_min = np.linalg.svd(j0, compute_uv=False)[-1]
        if (0.0 < sigma_min < 0.9 * threshold) if singular else (sigma_min > 2.0 * threshold):
            rows.append(o)
    return {key: np.stack([row[key] for row in rows]) for key in rows[0]}


def random_internals(rng: np.random.Generator, n: int) -> dict[str, np.ndarray]:
    return {
        "W": rng.normal(0.0, 0.4, (3, n, 7, 2)),
        "eps_hat": rng.normal(0.0, 0.5, (3, n, 2)),
        "qf": rng.normal(0.0, 1.0, (n, 2)),
        "tauf": rng.normal(0.0, 4.0, (n, 2)),
    }


def production(
    backend: str,
    obs: dict[str, np.ndarray],
    internals: dict[str, np.ndarray] | None,
    k: DSCGains,
    o: DSCOptions,
    dt: float,
) -> tuple[DSCController, np.ndarray]:
    """One control period of the production DSC from the given internal state (None: an episode start)."""
    n = obs["time"].shape[0]
    policy = DSCController(NominalModel(NOMINAL_PARAMS, dt, VMAX), n, k, o, backend=backend)
    if internals is not None:
        # A first period at t = 0 starts the episodes; then the state is replaced mid-episode.
        policy.predict({**obs, "time": np.zeros_like(obs["time"])})
        for key, value in internals.items():
            getattr(policy, key)[...] = value
    action, _ = policy.predict(obs, episode_start=np.zeros(n, dtype=bool))
    return policy, action


def row(obs: dict[str, np.ndarray], i: int) -> dict[str, np.ndarray]:
    return {key: value[i] for key, value in obs.items()}


def assert_close(name: str, actual: np.ndarray, expected: np.ndarray, rtol: float) -> None:
    """``|actual - expected| <= rtol * max |expected|`` over the batch (per quantity)."""
    scale = max(float(np.max(np.abs(expected))), 1e-12)
    err = float(np.max(np.abs(actual - expected)))
    assert err <= rtol * scale, f"{name}: max |difference| {err:.3g} against scale {scale:.3g}"


def transcribe(
    obs: dict[str, np.ndarray],
    internals: dict[str, np.ndarray],
    k: DSCGains,
    o: DSCOptions,
    slope: Callable[[float], float],
    lagrangian: Callable,
) -> list[dict]:
    return [
        paper_law(
            row(obs, i),
            internals["W"][:, i],
            internals["eps_hat"][:, i],
            internals["qf"][i],
            internals["tauf"][i],
            k,
            o,
            slope,
            lagrangian,
        )
        for i in range(obs["time"].shape[0])
    ]


SIGNALS = ("z1", "z2", "z3", "y2", "y3", "qbar", "taubar", "u")


# ----------------------------------------------------------------------------------------------
# The tests


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("which", list(OPTIONS))
@pytest.mark.parametrize("gains", ["paper", "distinct"])
def test_one_sample_matches_the_transcribed_law(nominal, backend, which, gains):
    """At the env's period: the virtual controls (4), (6), the voltage (9), the errors and filter
    errors, and the next weights, estimates and filter states, against the transcription under
    docs/model.md's sampled scheme, to round-off."""
    k, o = (DSCGains() if gains == "paper" else DISTINCT), OPTIONS[which]
    rng = np.random.default_rng([12, len(which), len(gains)])
    obs, internals = random_observations(rng, N, nominal), random_internals(rng, N)
    policy, action = production(backend, obs, internals, k, o, DT)

    def slope(eps: float) -> float:
        return -np.expm1(-DT / eps) / DT  # the filter's average slope over a held sample

    laws = transcribe(obs, internals, k, o, slope, nominal)
    signals = policy.signals
    for name in SIGNALS:
        assert_close(name, signals[name], np.stack([law[name] for law in laws]), TIGHT)
    np.testing.assert_allclose(action, signals["u"] / VMAX, rtol=1e-6, atol=1e-9)
    assert_close("eps", policy.eps, np.stack([law["eps"] for law in laws]), TIGHT)
    nexts = [
        sampled_update(
            law, internals["W"][:, i], internals["eps_hat"][:, i], internals["qf"][i], internals["tauf"][i], DT, o
        )
        for i, law in enumerate(laws)
    ]
    for key, axis in (("W", 1), ("eps_hat", 1), ("qf", 0), ("tauf", 0)):
        assert_close(key, getattr(policy, key), np.stack([nxt[key] for nxt in nexts], axis=axis), TIGHT)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("which", ["paper", "conventional"])
def test_the_small_period_limit_is_the_continuous_law(nominal, backend, which):
    """At dt = 1e-9 s the sampled scheme is the paper's continuous law: the derivatives fed forward
    are ``(qbar - qf)/eps_2`` and ``(taubar - tauf)/eps_3`` of (5), (8), and the weights and
    estimates change over one sample by dt times the right-hand sides of (12)-(13)."""
    k, o = DISTINCT, OPTIONS[which]
    rng = np.random.default_rng([13, len(which)])
    obs, internals = random_observations(rng, N, nominal, t_max=10.0), random_internals(rng, N)
    policy, _ = production(backend, obs, internals, k, o, TINY_DT)
    laws = transcribe(obs, internals, k, o, lambda eps: 1.0 / eps, nominal)
    signals = policy.signals
    for name in SIGNALS:
        assert_close(name, signals[name], np.stack([law[name] for law in laws]), LOOSE)
    rate_w = (policy.W - internals["W"]) / TINY_DT
    rate_e = (policy.eps_hat - internals["eps_hat"]) / TINY_DT
    for i in range(3):  # network by network: each law's scale differs
        assert_close(f"dW{i + 1}", rate_w[i], np.stack([law["dW"][i] for law in laws]), LOOSE)
        assert_close(f"deps_hat{i + 1}", rate_e[i], np.stack([law["dE"][i] for law in laws]), LOOSE)
    rate_qf = (policy.qf - internals["qf"]) / TINY_DT
    rate_tauf = (policy.tauf - internals["tauf"]) / TINY_DT
    assert_close(
        "dqf/dt (5)",
        rate_qf,
        np.stack([(law["qbar"] - internals["qf"][i]) / law["eps"][0] for i, law in enumerate(laws)]),
        LOOSE,
    )
    assert_close(
        "dtauf/dt (8)",
        rate_tauf,
        np.stack([(law["taubar"] - internals["tauf"][i]) / law["eps"][1] for i, law in enumerate(laws)]),
        LOOSE,
    )


@pytest.mark.parametrize("backend", BACKENDS)
def test_near_a_singular_jacobian_the_virtual_control_is_the_damped_inverse(nominal, backend):
    """Where ``sigma_min(J0)`` is below the threshold, (4) uses docs/model.md's damped least squares;
    (6) and (9) then follow from that ``qbar`` as everywhere else."""
    k, o = DISTINCT, DSCOptions()
    rng = np.random.default_rng(14)
    obs, internals = random_observations(rng, N, nominal, singular=True), random_internals(rng, N)
    policy, _ = production(backend, obs, internals, k, o, DT)
    laws = transcribe(obs, internals, k, o, lambda eps: -np.expm1(-DT / eps) / DT, nominal)
    for name in SIGNALS:
        assert_close(name, policy.signals[name], np.stack([law[name] for law in laws]), TIGHT)


@pytest.mark.parametrize("backend", BACKENDS)
def test_an_episode_starts_from_zero_weights_and_filters_at_their_inputs(nominal, backend):
    """(5), (8): ``dq_f(0) = qbar(0)``, ``tau_f(0) = taubar(0)``, so ``y2 = y3 = 0`` and nothing is
    fed forward; the networks start at zero and take their first step of (12)-(13)."""
    k, o = DISTINCT, DSCOptions()
    rng = np.random.default_rng(15)
    obs = random_observations(rng, N, nominal)
    policy, _ = production(backend, obs, None, k, o, DT)
    zero = {"W": np.zeros((3, N, 7, 2)), "eps_hat": np.zeros((3, N, 2))}
    for i in range(N):
        first = paper_law(
            row(obs, i),
            zero["W"][:, i],
            zero["eps_hat"][:, i],
            np.zeros(2),
            np.zeros(2),
            k,
            o,
            lambda eps: 0.0,
            nominal,
        )
        # The filter states are the first virtual controls: evaluate the law there.
        qf = first["qbar"]
        law = paper_law(
            row(obs, i), zero["W"][:, i], zero["eps_hat"][:, i], qf, np.zeros(2), k, o, lambda eps: 0.0, nominal
        )
        law = paper_law(
            row(obs, i), zero["W"][:, i], zero["eps_hat"][:, i], qf, law["taubar"], k, o, lambda eps: 0.0, nominal
        )
        for name in SIGNALS:
            assert_close(f"{name}[{i}]", policy.signals[name][i], law[name], TIGHT)
        nxt = sampled_update(law, zero["W"][:, i], zero["eps_hat"][:, i], qf, law["taubar"], DT, o)
        assert_close(f"W[{i}]", policy.W[:, i], nxt["W"], TIGHT)
        assert_close(f"eps_hat[{i}]", policy.eps_hat[:, i], nxt["eps_hat"], TIGHT)
    np.testing.assert_array_equal(policy.signals["y2"], 0.0)
    np.testing.assert_array_equal(policy.signals["y3"], 0.0)


def test_the_controller_reads_only_the_nominal_model(nominal):
    """The same law with the true robot's Lagrangian gives other voltages: the comparison above
    does see which model ``J0, B0, V0`` come from."""
    rng = np.random.default_rng(16)
    obs, internals = random_observations(rng, 8, nominal), random_internals(rng, 8)
    policy, _ = production("numpy", obs, internals, DSCGains(), DSCOptions(), DT)
    slope = lambda eps: -np.expm1(-DT / eps) / DT  # noqa: E731
    true_laws = transcribe(obs, internals, DSCGains(), DSCOptions(), slope, lagrangian_model(TRUE_PARAMS.robot))
    assert np.max(np.abs(policy.signals["u"] - np.stack([law["u"] for law in true_laws]))) > 1.0  # volts


# ----------------------------------------------------------------------------------------------
# The plant's right-hand side, (1) and (3), against the same Lagrangian.


@pytest.mark.parametrize("params", [TRUE_PARAMS, NOMINAL_PARAMS], ids=["true", "nominal"])
def test_plant_state_derivative_is_lagrange_and_the_motor_equation(params):
    """``ds/dt = (dg, M^-1 ((0, 0, 0, k_tau i) - c), (u - R i - k_e dq) / L)``: (1) with docs/model.md's
    Lagrangian and (3), against :func:`ffarm.physics.plant.state_derivative` at random states."""
    lagrangian = lagrangian_model(params.robot)
    m = params.motor
    rng = np.random.default_rng(17)
    s = np.concatenate(
        [rng.uniform(-np.pi, np.pi, (N, 5)), rng.normal(0.0, 2.0, (N, 5)), rng.normal(0.0, 3.0, (N, 2))], axis=-1
    )
    u = rng.normal(0.0, 30.0, (N, 2))
    expected = np.empty_like(s)
    b, j, v, jac = np.empty((N, 2, 2)), np.empty((N, 2, 2)), np.empty((N, 2)), np.empty((N, 2, 5))
    for i in range(N):
        g, dg, current = s[i, :5], s[i, 5:10], s[i, 10:]
        M, c, jac[i] = lagrangian(g, dg)
        forces = np.concatenate([np.zeros(3), m.k_tau * current])
        di = (u[i] - m.R * current - m.k_e * dg[3:]) / m.L  # (3)
        expected[i] = np.concatenate([dg, np.linalg.solve(M, forces - c), di])  # (1)
        b[i], j[i], v[i] = reduced(lagrangian, g, dg)
    actual = plant.state_derivative(params, s, u)
    # Any leading batch shape (the plant's contract): a (2, N/2) batch gives the same rows.
    np.testing.assert_array_equal(
        plant.state_derivative(params, s.reshape(2, N // 2, 12), u.reshape(2, N // 2, 2)), actual.reshape(2, N // 2, 12)
    )
    for name, cols in (("dg", slice(0, 5)), ("ddg (1)", slice(5, 10)), ("di/dt (3)", slice(10, 12))):
        assert_close(name, actual[:, cols], expected[:, cols], 1e-10)
    # (1) in the paper's reduced form, B ddq + V = tau, and the Jacobian of x' = J dg (batched calls).
    h_star, j_star, v_star = plant.generalized(params.robot, s[:, :5], s[:, 5:10])
    for name, a, e in (
        ("B", h_star, b),
        ("J*", j_star, j),
        ("V", v_star, v),
        ("J", plant.ee_jacobian(params.robot, s[:, :5]), jac),
    ):
        assert_close(name, a, e, 1e-10)


# ----------------------------------------------------------------------------------------------
# scripts/mutate.py's mutants, and the two deletions that used to go unnoticed.


def load_mutate():
    spec = importlib.util.spec_from_file_location("mutate", ROOT / "scripts" / "mutate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("mutate", module)  # its dataclass needs its module registered
    spec.loader.exec_module(module)
    return module


def test_mutants_are_single_terms_deleted_or_sign_flipped(tmp_path, monkeypatch):
    mutate = load_mutate()
    source = "def f(a, b, c, x):\n    x += a * b\n    y = (-a).sum(axis=-1)\n    return a - (b + c) + y\n"
    (tmp_path / "toy.py").write_text(source)
    monkeypatch.setattr(mutate, "ROOT", tmp_path)
    found = {
        (m.change.rsplit(" of `", 1)[0], mutate.apply(source, m).splitlines()[m.line - 1].strip())
        for m in mutate.mutants_of("toy.py", ("f",), [])
    }
    assert found == {
        ("delete the update `x += a * b`", "pass"),
        ("flip the update `x += a * b`", "x -= a * b"),
        ("flip the sign of term -a", "y = ((a)).sum(axis=-1)"),  # the axis=-1 is an index, not a term
        ("delete term +a", "return (-b - c + y)"),
        ("flip the sign of term +a", "return (-a - b - c + y)"),
        ("delete term -b", "return (a - c + y)"),
        ("flip the sign of term -b", "return (a + b - c + y)"),
        ("delete term -c", "return (a - b + y)"),
        ("flip the sign of term -c", "return (a - b + c + y)"),
        ("delete term +y", "return (a - b - c)"),
        ("flip the sign of term +y", "return (a - b - c - y)"),
    }


def test_the_listed_equivalent_mutants_are_equivalent():
    """scripts/mutate.py skips ``row[_X + 1]`` with ``_X`` deleted or negated: true while ``_X`` is 0."""
    from ffarm.control import dsc_kernel

    assert set(load_mutate().EQUIVALENT) == {("src/ffarm/control/dsc_kernel.py", "_period", "+_X")}
    assert dsc_kernel._X == 0


@pytest.mark.parametrize("term", ["+k.rho1 * mtv(j0, mv(j0, y2))", "-mtv(j0, z1)"])
def test_deleting_a_term_of_6_is_seen(nominal, term, monkeypatch):
    """Issue 12: deleting ``rho1 J0^T J0 y2`` or ``-J0^T z1`` from (6) passed every closed-loop test."""
    mutate = load_mutate()
    (m,) = [
        m
        for m in mutate.mutants_of("src/ffarm/control/dsc.py", ("DSCController._voltage",), [])
        if m.change.startswith(f"delete term {term} of `-k.k2 * z2")
    ]
    code = mutate._code_of(compile(mutate.apply((ROOT / m.path).read_text(), m), m.path, "exec"), m.function)
    monkeypatch.setattr(DSCController._voltage, "__code__", code)
    rng = np.random.default_rng(18)
    obs, internals = random_observations(rng, 4, nominal), random_internals(rng, 4)
    policy, _ = production("numpy", obs, internals, DSCGains(), DSCOptions(), DT)
    laws = transcribe(obs, internals, DSCGains(), DSCOptions(), lambda eps: -np.expm1(-DT / eps) / DT, nominal)
    expected = np.stack([law["taubar"] for law in laws])
    assert np.max(np.abs(policy.signals["taubar"] - expected)) > 1e-3 * np.max(np.abs(expected))
