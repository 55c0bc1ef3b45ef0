"""The compiled DSC (:mod:`ffarm.control.dsc_kernel`) against its numpy reference (``backend="numpy"``).

Both controllers see the same observations, whole episodes long (the plant is driven by the
reference's actions), and must agree in the voltage and in every internal state to 1e-10
of each quantity's scale: the kernel computes the same formulas, so only round-off may differ.
"""

from __future__ import annotations

import numpy as np
import pytest

from ffarm.control import DSCController, dsc_kernel, make_baseline
from ffarm.control.linalg import damped_solve
from ffarm.environments.arm import FreeFloatingArmEnv
from ffarm.environments.registration import load_scenario

TOLERANCE = 1e-10  # of the largest magnitude each quantity reaches over the episode


def internals(policy: DSCController) -> dict[str, np.ndarray]:
    return {
        "W": policy.W,
        "eps_hat": policy.eps_hat,
        "qf": policy.qf,
        "tauf": policy.tauf,
        "eps": policy.eps,
        **policy.signals,
    }


def lockstep(
    envs: list, reference: DSCController, compiled: DSCController, seeds: list[int], steps: int | None = None
) -> dict[str, tuple[float, float]]:
    """Run ``len(envs)`` episodes as one batch (a row per env); return ``{quantity: (max |difference|, max |reference|)}``."""
    observations = [env.reset(seed=seed)[0] for env, seed in zip(envs, seeds)]
    n, batched = len(envs), len(envs) > 1
    done = np.zeros(n, dtype=bool)
    worst: dict[str, list[float]] = {}
    for _ in range(steps or envs[0].unwrapped.max_steps):
        obs = {k: np.stack([o[k] for o in observations]) for k in observations[0]} if batched else observations[0]
        ref_action, _ = reference.predict(obs)
        fast_action, _ = compiled.predict(obs)
        assert fast_action.dtype == np.float32 and fast_action.shape == ref_action.shape
        # float32 actions: equal up to the rounding of values that agree to 1e-10 before it.
        np.testing.assert_allclose(fast_action, ref_action, rtol=2e-7, atol=1e-12)
        ref, fast = internals(reference), internals(compiled)
        for key in ref:
            diff, scale = float(np.max(np.abs(fast[key] - ref[key]))), float(np.max(np.abs(ref[key])))
            entry = worst.setdefault(key, [0.0, 0.0])
            entry[0], entry[1] = max(entry[0], diff), max(entry[1], scale)
        ref_action = ref_action.reshape(n, 2)
        for i, env in enumerate(envs):
            if not done[i]:
                observations[i], _, terminated, truncated, _ = env.step(ref_action[i])
                done[i] = terminated or truncated
        if done.all():
            break
    assert reference.nonfinite_actions == compiled.nonfinite_actions == 0
    return {key: (d, s) for key, (d, s) in worst.items()}


def assert_agree(worst: dict[str, tuple[float, float]]) -> None:
    assert set(worst) == {"W", "eps_hat", "qf", "tauf", "eps", *dsc_kernel.SIGNALS}
    for key, (diff, scale) in worst.items():
        assert diff <= TOLERANCE * max(scale, 1e-300), (key, diff, scale)


def pair(model, n_envs: int = 1, baseline: str = "dsc", **overrides) -> tuple[DSCController, DSCController]:
    compiled = make_baseline(baseline, model, n_envs=n_envs, **overrides)
    reference = DSCController(model, n_envs, compiled.gains, compiled.options, backend="numpy")
    assert compiled.backend == "numba"
    return reference, compiled


@pytest.mark.parametrize(
    ("baseline", "overrides"),
    [
        ("dsc", {}),
        ("dsc-no-nn", {}),
        ("dsc-conventional", {}),
        ("dsc", {"eps_floor": 2e-3}),
        ("dsc", {"schedule": "power", "decay": 2.0}),
    ],
)
def test_compiled_dsc_equals_the_reference_on_the_paper_scenario(baseline, overrides):
    env = load_scenario("paper").make()
    reference, compiled = pair(env.unwrapped.nominal_model, 1, baseline, **overrides)
    worst = lockstep([env], reference, compiled, [0])
    assert_agree(worst)
    if baseline == "dsc-no-nn":
        assert worst["W"] == (0.0, 0.0)  # no compensators: the networks never move
    else:
        assert worst["W"][1] > 0.1  # the networks did adapt: the comparison is not vacuous


def test_compiled_dsc_equals_the_reference_on_uncertain_plants_as_a_batch():
    """Three seeds of the uncertain scenario (random true plant and start) in one batch of three."""
    scenario = load_scenario("uncertain")
    envs = [scenario.make() for _ in range(3)]
    reference, compiled = pair(envs[0].unwrapped.nominal_model, 3)
    assert_agree(lockstep(envs, reference, compiled, [1, 2, 3]))


def test_compiled_dsc_equals_the_reference_past_the_direct_pass_limit():
    """The paper's long run: after t = 38 s eps is far below dt (the regime that needs the implicit coupling)."""
    env = FreeFloatingArmEnv(duration=60.0)
    reference, compiled = pair(env.nominal_model)
    worst = lockstep([env], reference, compiled, [0])
    assert_agree(worst)
    assert compiled.eps[0, 0] < 0.02 * env.dt  # 1.2e-4 s at 60 s


def test_restarts_mid_batch_match_the_reference():
    """Episode starts announced, unannounced (the clock going back) and after reset(), in a batch of two."""
    env = FreeFloatingArmEnv(joint_angle_noise=0.3, duration=5.0)
    reference, compiled = pair(env.nominal_model, 2)
    obs, _ = env.reset(seed=4)
    trace = [obs]
    for _ in range(80):
        obs, *_ = env.step(make_baseline("computed-torque", env.nominal_model).predict(obs)[0])
        trace.append(obs)
    stacked = lambda a, b: {k: np.stack([a[k], b[k]]) for k in a}  # noqa: E731
    schedule = [(trace[k], trace[k], None) for k in range(40)]
    schedule += [(trace[0], trace[40], np.array([True, False]))]  # announced start of env 0
    schedule += [(trace[k - 40], trace[k], None) for k in range(41, 60)]
    schedule += [(trace[20], trace[0], None)]  # env 1's clock goes back: a start nobody announced
    for a, b, start in schedule:
        ref, _ = reference.predict(stacked(a, b), episode_start=start)
        fast, _ = compiled.predict(stacked(a, b), episode_start=start)
        np.testing.assert_allclose(fast, ref, rtol=2e-7, atol=1e-12)
        for key, value in internals(reference).items():
            np.testing.assert_allclose(internals(compiled)[key], value, rtol=1e-10, atol=1e-12, err_msg=key)
    for policy in (reference, compiled):
        policy.reset()
    np.testing.assert_array_equal(
        compiled.predict(stacked(trace[0], trace[0]))[0], reference.predict(stacked(trace[0], trace[0]))[0]
    )


def test_serial_and_parallel_kernels_are_bit_identical():
    env = FreeFloatingArmEnv(param_spread=0.2, joint_angle_noise=0.2)
    n = 70
    rng = np.random.default_rng(0)
    policy = make_baseline("dsc", env.nominal_model, n_envs=n)
    rows = []
    for seed in range(n):
        obs, _ = env.reset(seed=seed)
        for _ in range(int(rng.integers(1, 30))):
            obs, *_ = env.step(rng.uniform(-0.05, 0.05, 2))
        rows.append(np.concatenate([obs[k] for k in dsc_kernel.OBS_KEYS]))
    rows = np.array(rows)
    # The kernels read the columns of the policy's gathered rows.
    np.testing.assert_array_equal(
        policy._gather({k: rows[:, policy._columns[k]] for k in dsc_kernel.OBS_KEYS})[0], rows
    )
    outputs = []
    for kernel in (dsc_kernel.step_serial, dsc_kernel.step_parallel):
        state = [
            np.zeros(n, dtype=bool),
            np.full(n, -np.inf),
            policy._constants,
            np.zeros((3, n, 7, 2)),
            np.zeros((3, n, 2)),
            np.zeros((n, 2)),
            np.zeros((n, 2)),
            np.zeros((n, 2)),
            np.zeros((n, 3, 7)),
            np.zeros((n, 8, 2)),
        ]
        action = np.empty((n, 2), dtype=np.float32)
        for shift in (0.0, 0.01, 0.02):  # three periods: the second and third continue the episodes
            later = rows.copy()
            later[:, -1] += shift
            assert kernel(later, np.zeros(n, dtype=bool), *state, action) == 0
        outputs.append([action, *state[3:]])
    for fast, slow in zip(*outputs):
        np.testing.assert_array_equal(fast, slow)


def test_bad_backend_and_bad_observations_are_named():
    env = FreeFloatingArmEnv()
    with pytest.raises(ValueError, match="backend must be 'numba' or 'numpy'"):
        DSCController(env.nominal_model, backend="cuda")
    obs, _ = env.reset()
    policy = make_baseline("dsc", env.nominal_model)
    with pytest.raises(ValueError, match=r"joint_pos 2.*got shapes"):
        policy.predict({**obs, "joint_pos": np.zeros(3)})
    with pytest.raises(KeyError, match=r"lacks the key\(s\) \['torque'\]"):
        policy.predict({k: v for k, v in obs.items() if k != "torque"})


def test_a_non_finite_observation_gives_zero_volts_and_is_counted():
    env = FreeFloatingArmEnv()
    obs, _ = env.reset()
    for backend in ("numba", "numpy"):
        policy = DSCController(env.nominal_model, backend=backend)
        action, _ = policy.predict({**obs, "torque": np.array([np.nan, 0.0])})
        assert np.all(np.isfinite(action)) and policy.nonfinite_actions == 1, backend


def test_kernel_building_blocks_match_the_numpy_functions():
    """The closed-form H*, J*, V* against plant.generalized (LU of the 5x5 mass matrix), and the damped inverse."""
    env = FreeFloatingArmEnv()
    model = env.nominal_model
    policy = make_baseline("dsc", model)
    rng = np.random.default_rng(1)
    g, dg = rng.uniform(-3, 3, (200, 5)), rng.uniform(-2, 2, (200, 5))
    b0, j0, v0 = model.generalized(g, dg)
    for k in range(len(g)):
        out = np.array(
            dsc_kernel._generalized(policy._constants, g[k, 2], g[k, 3], g[k, 4], dg[k, 2], dg[k, 3], dg[k, 4])
        )
        np.testing.assert_allclose(out[:4], b0[k].ravel(), rtol=1e-12, atol=1e-12 * np.abs(b0[k]).max())
        np.testing.assert_allclose(out[4:8], j0[k].ravel(), rtol=1e-12, atol=1e-12 * np.abs(j0[k]).max())
        np.testing.assert_allclose(out[8:], v0[k], rtol=1e-12, atol=1e-12 * (1 + np.abs(v0[k]).max()))
    # The batched form computed torque uses, from the robot-only constants.
    for got, want in zip(dsc_kernel.generalized(dsc_kernel.model_constants(model), g, dg), (b0, j0, v0)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12 * (1 + np.abs(want).max()))
    j = np.concatenate([rng.normal(size=(50, 2, 2)), [[[1.0, 2.0], [2.0, 4.0]], [[0.0, 0.0], [0.0, 0.0]]]])
    j[:10] *= 1e-2  # near-singular ones: the damping is active
    v = rng.normal(size=(len(j), 2))
    expected = damped_solve(j, v, 0.05, 0.05)
    for k in range(len(j)):
        got = dsc_kernel._damped_solve(*j[k].ravel(), *v[k], 0.05, 0.05)
        np.testing.assert_allclose(got, expected[k], rtol=1e-12, atol=1e-14)
