"""The spatial free-floating robot: a 6-DoF base and an n-joint arm driven by DC motors (``pip install ffarm[spatial]``).

:mod:`.params` (reference robot, true and nominal sets) needs numpy only; :mod:`.plant` needs
MuJoCo and :mod:`.pinocchio_model` Pinocchio, both in the ``spatial`` extra.
"""
