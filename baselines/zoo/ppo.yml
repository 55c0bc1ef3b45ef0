# rl-baselines3-zoo hyperparameters for ffarm's environments (the zoo's hyperparams/ppo.yml format):
#
#   python -m rl_zoo3.train --algo ppo --env FreeFloatingArm-v0 --gym-packages ffarm --conf-file ffarm.learning.zoo.ppo
#
# (`--conf-file baselines/zoo/ppo.yml` reads this file directly; the module works from any
# install.) The zoo's own default picks MlpPolicy, which SB3 refuses for the Dict observation:
# MultiInputPolicy flattens and concatenates its entries. The values are `ffarm train --algo ppo
# --base none`'s ([scratch.ppo] of baselines/hyperparams.toml): the agent commands the whole
# normalized voltage from the raw observation. `default` covers every other scenario id
# (FreeFloatingArmUncertain-v0, FreeFloatingArmTumbling-v1, ...). The residual agents are
# ffarm train's (the DSC base needs ffarm's wrapper chain). ppo-scratch's action repeat (5) and
# reward normalisation carry over (env_wrapper, normalize); its log-error reward term
# (log_error_weight) is ffarm train's own, and 256 environments in the zoo's DummyVecEnv run
# about 20x slower than on ffarm's native batch (README, Training throughput).
FreeFloatingArm-v0: &from-scratch
  n_envs: 256
  n_timesteps: !!float 1e6
  policy: 'MultiInputPolicy'
  env_wrapper:
    - ffarm.environments.wrappers.ActionRepeat:
        repeat: 5
  normalize: "{'norm_obs': False, 'norm_reward': True}"
  learning_rate: !!float 1e-3
  n_steps: 32
  batch_size: 2048
  n_epochs: 5
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  policy_kwargs: "dict(net_arch=[256, 256], log_std_init=-2.0)"
default: *from-scratch
