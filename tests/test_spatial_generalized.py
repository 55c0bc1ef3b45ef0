"""The compiled generalized quantities (``generalized_rows``) against MuJoCo's (``generalized``), and the spatial
controllers on them: closed loop against the MuJoCo path, and batched rows of the vector env against single envs.

Tolerances (measured at these seeds): ``J*``, ``H*``, ``c*`` agree to 1e-10 relative (rounding; measured 2e-14);
the kernel's ``a0`` (``dJ qvel`` exact) agrees with the central difference of the tip velocity along the state's
derivative to 1e-8 relative (measured 2e-10, the difference's own error), MuJoCo's (a forward difference of ``J``)
with the kernel's to 1e-5 (measured 4e-6). Closed loop over the 20-s circle, the end-effector position (float64,
from the state) of the kernel path and the MuJoCo path agree to 1e-9 m for the DSC and the transpose-Jacobian law,
which do not read ``a0`` (measured 0: the float32 actions absorb the rounding); computed torque reads it, so there
the finite difference's error shows, bounded at 1e-7 m (measured 3.6e-9 m). N rows of the vector env with one
batched controller equal N single envs each with its own controller to 1e-9 m (rounding of the stacked linear algebra).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("mujoco", reason="the spatial extra is not installed (pip install ffarm[spatial])")

import ffarm  # noqa: F401  (registers the ids)
from ffarm.control.spatial import SPATIAL_CONTROLLERS, damped_pinv, make_spatial_baseline
from ffarm.environments.registration import SPATIAL_ID
from ffarm.environments.spatial import FreeFloatingArm3DEnv
from ffarm.physics.spatial.generalized import generalized, generalized_rows
from ffarm.physics.spatial.params import spatial_preset
from ffarm.physics.spatial.plant import BASE_QVEL, SpatialPlant


def random_states(plant: SpatialPlant, rows: int, seed: int) -> np.ndarray:
    """States with random base attitude, joint angles, twist (non-zero momentum), rates and currents."""
    rng = np.random.default_rng(seed)
    n = plant.n
    return np.array(
        [
            plant.state(
                rng.uniform(-2, 2, n),
                base_quat=rng.normal(size=4),
                qvel=rng.normal(size=6 + n),
                current=rng.normal(size=n),
            )
            for _ in range(rows)
        ]
    )


@pytest.mark.parametrize("n", [7, 6])
def test_kernel_equals_mujoco_at_random_states(n: int) -> None:
    plant = SpatialPlant(spatial_preset("nominal", n))
    states = random_states(plant, 20, 11_000 + n)
    qpos, qvel = states[:, : plant.nq], states[:, plant.nq : plant.nq + plant.nv]
    rows = generalized_rows(plant.P, qpos, qvel)
    assert rows.jacobian.shape == (20, 3, n) and rows.inertia.shape == (20, n, n) and rows.drift.shape == (20, 3)
    for k, s in enumerate(states):
        ref = generalized(plant, qpos[k], qvel[k])
        for name in ("jacobian", "inertia", "bias"):
            ours, theirs = getattr(rows, name)[k], getattr(ref, name)
            assert np.abs(ours - theirs).max() < 1e-10 * np.abs(theirs).max(), (name, k)
        assert np.array_equal(rows.inertia[k], rows.inertia[k].T)
        # a0 = ddx - J* ddq: against the central difference of the tip velocity along ds.
        ds = plant.derivative(s, np.zeros(n))
        h = 1e-6
        ddx = (plant.tip(s + h * ds)[1] - plant.tip(s - h * ds)[1]) / (2 * h)
        exact = ddx - rows.jacobian[k] @ ds[plant.nq + BASE_QVEL : plant.nq + plant.nv]
        assert np.linalg.norm(rows.drift[k] - exact) < 1e-8 * np.linalg.norm(ddx), k
        assert np.linalg.norm(ref.drift - rows.drift[k]) < 1e-5 * np.linalg.norm(rows.drift[k]), k


def test_bad_shapes_raise_clear_errors() -> None:
    plant = SpatialPlant(spatial_preset("nominal", 7))
    with pytest.raises(ValueError, match=r"qpos and qvel must be \(rows, 7 \+ n\)"):
        generalized_rows(plant.P, np.zeros(14), np.zeros(13))
    with pytest.raises(ValueError, match=r"qpos and qvel must be"):
        generalized_rows(plant.P, np.zeros((2, 14)), np.zeros((2, 12)))
    with pytest.raises(ValueError, match="P must be the packed parameters of a 6-joint model"):
        generalized_rows(plant.P, np.zeros((2, 13)), np.zeros((2, 12)))
    with pytest.raises(ValueError, match="engine must be 'kernel' or 'mujoco'"):
        make_spatial_baseline("dsc", FreeFloatingArm3DEnv(), engine="pinocchio")  # type: ignore[arg-type]


def closed_loop(name: str, engine: str, steps: int) -> np.ndarray:
    """The end-effector positions (float64, from the state) along ``steps`` periods of the controller ``name``."""
    env = FreeFloatingArm3DEnv()
    policy = make_spatial_baseline(name, env, engine=engine)  # type: ignore[arg-type]
    obs, _ = env.reset(seed=20_100)
    tips = [env.plant.tip(env.state)[0]]
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(policy.predict(obs)[0])
        tips.append(env.plant.tip(env.state)[0])
        assert not terminated
    return np.array(tips)


@pytest.mark.parametrize(
    ("name", "tolerance"), [("dsc", 1e-9), ("transpose-jacobian", 1e-9), ("computed-torque", 1e-7)]
)
def test_closed_loop_kernel_path_is_the_mujoco_path(name: str, tolerance: float) -> None:
    kernel, mujoco = closed_loop(name, "kernel", 2000), closed_loop(name, "mujoco", 2000)
    assert np.abs(kernel - kernel[0]).max() > 0.1  # the end effector moved: the agreement is not trivial
    assert np.abs(kernel - mujoco).max() < tolerance


@pytest.mark.parametrize("name", sorted(SPATIAL_CONTROLLERS))
def test_vector_rows_are_single_envs_each_with_its_controller(name: str) -> None:
    n, steps = 3, 600
    kwargs = {"joint_angle_noise": 0.1}
    vector = gym.make_vec(SPATIAL_ID, n, vectorization_mode="vector_entry_point", **kwargs)
    batch = make_spatial_baseline(name, vector.unwrapped, n_envs=n)
    obs, _ = vector.reset(seed=20_200)
    singles = [FreeFloatingArm3DEnv(**kwargs) for _ in range(n)]
    alone = [make_spatial_baseline(name, env) for env in singles]
    single_obs = [env.reset(seed=20_200 + i)[0] for i, env in enumerate(singles)]
    worst = spread = 0.0
    for _ in range(steps):
        obs, *_ = vector.step(batch.predict(obs)[0])
        spread = max(spread, float(np.abs(obs["ee_pos"][0] - obs["ee_pos"][1]).max()))
        for i, env in enumerate(singles):
            single_obs[i], *_ = env.step(alone[i].predict(single_obs[i])[0])
            worst = max(worst, float(np.abs(obs["ee_pos"][i] - single_obs[i]["ee_pos"]).max()))
    assert spread > 1e-2  # the rows differ (each its own initial joint angles): not one episode three times
    assert worst < 1e-9


@pytest.mark.parametrize("n", [7, 3, 2])
def test_damped_pinv_is_the_svd_formula(n: int) -> None:
    """``J# = V S (S^2 + lambda^2)^-1 U^T`` (the SVD form of the rule) for a stack of well-conditioned, nearly
    singular (damped) and rank-deficient Jacobians: to 1e-9 relative (measured 7e-15)."""
    rng = np.random.default_rng(11_400 + n)
    j = rng.normal(scale=0.3, size=(12, 3, n))
    k = min(3, n)
    for row, sigma_min in ((1, 0.01), (2, 0.0)):  # nearly singular (damped), then rank-deficient
        u, _, vt = np.linalg.svd(j[row], full_matrices=False)
        j[row] = (u * np.r_[np.linspace(1.0, 0.5, k - 1), sigma_min]) @ vt
    threshold, max_damping = 0.05, 0.05
    u, sigma, vt = np.linalg.svd(j, full_matrices=False)
    lam2 = max_damping**2 * np.clip(1.0 - (sigma[:, -1:] / threshold) ** 2, 0.0, 1.0)
    expected = (np.swapaxes(vt, 1, 2) * (sigma / (sigma**2 + lam2))[:, None, :]) @ np.swapaxes(u, 1, 2)
    assert lam2[1, 0] > 0 and lam2[2, 0] == pytest.approx(max_damping**2)
    got = damped_pinv(j, threshold, max_damping)
    assert np.abs(got - expected).max() < 1e-9 * np.abs(expected).max()
    assert np.allclose(damped_pinv(j[0], threshold, max_damping), got[0], rtol=1e-12, atol=0)  # one J alone


def test_observations_of_the_wrong_shape_raise_before_the_compiled_laws() -> None:
    env = FreeFloatingArm3DEnv()
    obs, _ = env.reset(seed=20_300)
    for name in ("dsc", "computed-torque", "transpose-jacobian"):
        policy = make_spatial_baseline(name, env)
        with pytest.raises(ValueError, match=r"observation's target_acc must have 3 entries \(per row\)"):
            policy.predict({**obs, "target_acc": obs["target_acc"][:2]})
        with pytest.raises(ValueError, match="observation's torque must have 7 entries"):
            policy.predict({k: np.stack([v, v]) if k != "torque" else np.zeros((2, 6)) for k, v in obs.items()})
