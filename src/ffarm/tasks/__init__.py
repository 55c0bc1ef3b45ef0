"""What the robot is asked to do: desired trajectories, voltage disturbances and their feasibility (the scenario specs of
``envs/`` are registered by :mod:`ffarm.environments.registration`, which needs the environment's configuration)."""
