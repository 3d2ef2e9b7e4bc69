"""SmoothTurn: agile sequential local navigation for the Unitree Go2 in MuJoCo.

Public modules (contracts documented in docs/api.md):

- :mod:`smoothturn.go2`    Go2 constants, MuJoCo and Pinocchio models from one URDF
- :mod:`smoothturn.sim`    MotorCommand, RobotState, SimConfig, Randomization, Simulation (batched)
- :mod:`smoothturn.task`   reach conditions, GoalTracker, lookahead window, rewards, sampler, curriculum
- :mod:`smoothturn.tracks` the paper's tracks and track files
- :mod:`smoothturn.controllers`, :mod:`smoothturn.planners`, :mod:`smoothturn.eval`
"""
__version__ = "0.1.0"
