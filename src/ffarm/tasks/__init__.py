"""What the robot is asked to do: desired trajectories, voltage disturbances, and the scenario specs of ``envs/``."""
