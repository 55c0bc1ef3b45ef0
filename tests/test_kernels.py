"""The compiled kernels (ffarm.physics.kernels) against the numpy reference (ffarm.physics.plant)."""

from __future__ import annotations

import numpy as np
import pytest

from ffarm.physics import kernels, layout, plant
from ffarm.physics.plant import PlantParams

N = 64
TOL = 1e-12  # relative to the size of each quantity


def close(a: np.ndarray, b: np.ndarray) -> bool:
    scale = 1.0 + np.abs(b)
    return bool(np.all(np.abs(a - b) <= TOL * scale))


def unpack(row: np.ndarray) -> PlantParams:
    values = dict(zip(kernels.PARAM_NAMES, row.tolist()))
    robot = {k: values[k] for k in kernels.PARAM_NAMES[:11]}
    motor = {k: values[k] for k in kernels.PARAM_NAMES[11:]}
    return PlantParams.from_dict({"robot": robot, "motor": motor})


@pytest.fixture(scope="module")
def batch() -> tuple[np.ndarray, list[PlantParams], np.ndarray, np.ndarray]:
    """Random parameters (up to 40 % off Table I), states and voltages."""
    rng = np.random.default_rng(12345)
    params = [plant.TRUE_PARAMS.perturbed(0.4, rng) for _ in range(N)]
    P = np.array([kernels.pack_params(p) for p in params])
    S = np.concatenate(
        [
            rng.uniform(-2, 2, (N, 2)),
            rng.uniform(-np.pi, np.pi, (N, 3)),
            rng.normal(0, 3, (N, 5)),
            rng.normal(0, 20, (N, 2)),
        ],
        axis=1,
    )
    U = rng.uniform(-250, 250, (N, 2))
    return P, params, S, U


def test_pack_params_round_trip(batch):
    P, params, _, _ = batch
    assert kernels.N_PARAMS == 15
    for row, p in zip(P, params):
        assert unpack(row) == p


def test_state_derivative_matches_plant(batch):
    P, params, S, U = batch
    fast = kernels.state_derivative(P, S, U)
    ref = np.array([plant.state_derivative(p, s, u) for p, s, u in zip(params, S, U)])
    assert close(fast, ref)


def test_rk4_step_matches_plant(batch):
    P, params, S, U = batch
    fast = kernels.rk4_step(P, S, U, 0.01, 8)
    ref = np.array([plant.rk4_step(p, s, u, 0.01, 8) for p, s, u in zip(params, S, U)])
    assert close(fast, ref)


def test_step_states_matches_plant_step(batch):
    """The environment's integrator: RK4 and the projection onto momentum and centre of mass."""
    P, params, S, U = batch
    fast = kernels.step_states(P, S, U, 0.01, 8)
    ref = np.array([plant.step(p, s, u, 0.01, 8) for p, s, u in zip(params, S, U)])
    assert close(fast, ref)


def _tables(length: int = 8) -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(length) * 0.01
    targets = np.stack(
        [0.3 * np.sin(t), 1.6 + 0.3 * np.cos(t), 0.3 * np.cos(t), -0.3 * np.sin(t), -0.3 * np.sin(t), -0.3 * np.cos(t)],
        axis=-1,
    )
    return targets, np.zeros((length, 2))


def _cfg(obs_noise: float = 0.0) -> np.ndarray:
    cfg = np.zeros(layout.N_CONFIG)
    cfg[
        [
            layout.CFG_DT,
            layout.CFG_SUBSTEPS,
            layout.CFG_MAX_VOLTAGE,
            layout.CFG_OBS_NOISE,
            layout.CFG_ERROR_WEIGHT,
            layout.CFG_VOLTAGE_WEIGHT,
            layout.CFG_MAX_ERROR,
            layout.CFG_MAX_RATE,
            layout.CFG_MAX_CURRENT,
        ]
    ] = (0.01, 8, 250.0, obs_noise, 1.0, 0.01, 100.0, 1e6, 1e6)
    cfg[[layout.CFG_CURRENT_LIMIT, layout.CFG_DRIVE_SUPPLY]] = np.inf  # the ideal drive
    return cfg


def test_observation_matches_plant(batch):
    """Every quantity of an observation row, and the momentum, from the numpy reference
    (for a subset of the rows, in another order)."""
    P, params, S, U = batch
    targets, _ = _tables()
    steps = np.full(N, 3, dtype=np.int64)
    rows = np.arange(N)[::-3].copy()
    obs, aux = np.empty((len(rows), layout.OBS_SIZE)), np.empty((len(rows), layout.AUX_SIZE))
    kernels.observe(P, S, U, steps, rows, targets, _cfg(), np.zeros((N, 20)), obs, aux)
    for e, o, a in zip(rows, obs, aux):
        p, s, u = params[e], S[e], U[e]
        g, dg, i = s[:5], s[5:10], s[10:]
        ds = plant.state_derivative(p, s, u)
        expected = np.concatenate(
            [
                plant.ee_position(p.robot, g),
                plant.ee_velocity(p.robot, g, dg),
                targets[3],
                g[:3],
                dg[:3],
                g[3:],
                dg[3:],
                ds[8:10],
                plant.torque(p.motor, i),
                p.motor.k_tau * ds[10:12],
                [0.03],
            ]
        )
        assert close(o, expected)
        assert close(a[layout.AUX_MOMENTUM : layout.AUX_MOMENTUM + 3], plant.momentum(p.robot, g, dg))
        assert a[layout.AUX_ERROR] == pytest.approx(np.linalg.norm(expected[0:2] - expected[4:6]), rel=1e-14)
        assert a[layout.AUX_TIME] == 0.03


def test_observation_noise_goes_to_sensor_entries_only(batch):
    P, _, S, U = batch
    targets, _ = _tables()
    steps = np.full(N, 3, dtype=np.int64)
    noise = np.random.default_rng(0).standard_normal((N, layout.NOISE_SIZE))
    out = []
    for sigma in (0.0, 0.5):
        obs, aux = np.empty((N, layout.OBS_SIZE)), np.empty((N, layout.AUX_SIZE))
        kernels.observe(P, S, U, steps, np.arange(N), targets, _cfg(sigma), noise, obs, aux)
        out.append(obs)
    sensors = np.r_[0:4, 10:26]
    np.testing.assert_allclose(out[1][:, sensors] - out[0][:, sensors], 0.5 * noise, atol=1e-12)
    np.testing.assert_array_equal(out[1][:, 4:10], out[0][:, 4:10])
    np.testing.assert_array_equal(out[1][:, 26], out[0][:, 26])


def _step(kernel, P, S, actions, cfg, steps=None):
    n = len(S)
    targets, disturbances = _tables()
    S, U = S.copy(), np.zeros((n, 2))
    steps = np.zeros(n, dtype=np.int64) if steps is None else steps
    obs, aux, codes = np.empty((n, layout.OBS_SIZE)), np.empty((n, layout.AUX_SIZE)), np.empty(n, dtype=np.int8)
    status = kernel(
        P,
        S,
        U,
        steps,
        actions,
        np.ones(n, dtype=np.bool_),
        targets,
        disturbances,
        cfg,
        np.zeros((n, 20)),
        obs,
        aux,
        codes,
        2,
    )
    return status, S, obs, aux, codes


def test_step_serial_and_parallel_agree_with_plant_step(batch):
    P, params, S, _ = batch
    actions = np.random.default_rng(1).uniform(-1.5, 1.5, (N, 2))
    results = [_step(k, P, S, actions, _cfg()) for k in (kernels.step_serial, kernels.step_parallel)]
    for a, b in zip(results[0], results[1]):
        np.testing.assert_array_equal(a, b)
    status, S1, obs, aux, codes = results[0]
    assert status == kernels.STEP_OK
    voltage = np.clip(actions, -1, 1) * 250.0
    assert close(S1, np.array([plant.step(p, s, u, 0.01, 8) for p, s, u in zip(params, S, voltage)]))
    np.testing.assert_array_equal(aux[:, layout.AUX_VOLTAGE : layout.AUX_VOLTAGE + 2], voltage)
    np.testing.assert_array_equal(aux[:, layout.AUX_CLIPPED], np.any(np.abs(actions) > 1, axis=1))
    np.testing.assert_allclose(
        aux[:, layout.AUX_REWARD_VOLTAGE], -0.01 * (np.clip(actions, -1, 1) ** 2).sum(1), rtol=1e-14
    )


def test_step_termination_codes():
    P = np.tile(kernels.pack_params(plant.TRUE_PARAMS), (3, 1))
    S = np.tile(plant.initial_state(np.array([0.0, 0.0, 0.0, -2.0, 2.0])), (3, 1))
    S[1, 8] = 50.0  # a fast joint
    S[2, 0] = 10.0  # base far from the target
    cfg = _cfg()
    cfg[layout.CFG_MAX_RATE] = 40.0
    cfg[layout.CFG_MAX_ERROR] = 3.0
    _, _, _, _, codes = _step(kernels.step_serial, P, S, np.zeros((3, 2)), cfg)
    assert codes.tolist() == [layout.NOT_DONE, layout.RUNAWAY, layout.TRACKING_BOUND]
    S[0, 10] = 1e150  # finite, but overflows within the step: the state is restored
    _, S1, obs, _, codes = _step(kernels.step_serial, P[:1], S[:1], np.zeros((1, 2)), cfg)
    assert codes[0] == layout.NON_FINITE
    np.testing.assert_array_equal(S1, S[:1])
    assert np.all(np.isfinite(obs))


def test_step_refuses_bad_actions_and_short_tables(batch):
    P, _, S, _ = batch
    actions = np.zeros((N, 2))
    actions[5, 1] = np.nan
    for kernel in (kernels.step_serial, kernels.step_parallel):
        status, S1, _, _, _ = _step(kernel, P, S, actions, _cfg())
        assert status == kernels.STEP_BAD_ACTION
        np.testing.assert_array_equal(S1, S)
        status, S1, _, _, _ = _step(kernel, P, S, np.zeros((N, 2)), _cfg(), steps=np.full(N, 7, dtype=np.int64))
        assert status == kernels.STEP_SHORT_TABLE
        np.testing.assert_array_equal(S1, S)
