"""A second task: a DC motor's shaft angle under a load whose inertia varies ten-fold, with an actuator lag.

The command u is a torque (clipped to a box) reaching the shaft through a first-order lag tau_m; the shaft obeys
J omega' = torque - b omega - T_L; the error is the angle's, e = theta_d - theta (one channel). With a PI law the
loop is third order plus the integral, and its stable gains shrink as the inertia grows (for a P law, Routh's
bound kp < b / tau_m + b^2 / J): one gain is stable for most of the training draws and not for the heaviest. A
constant load torque T_L per trajectory needs the integral to hold the goal. docs/tasks.md says why this plant.
"""

from peglab.envs.motor.config import MotorConfig, validate
from peglab.envs.registry import Task, register

PARAMS = ("J", "b", "tau_m", "T_L")  # a trajectory's mu
GOALS = ("theta_d",)
INITS = ("theta0",)

MOTOR = register(Task(
    "motor", config=MotorConfig, sim="peglab.envs.motor.sim:MotorSim", channels=("theta",), meanings=("angle",),
    outputs=("theta",), actions=1,
    params=PARAMS, goals=GOALS, inits=INITS, validate=validate, error_key="angle_error",
    integral_key="angle_error_integral",
    tail_scales=(0.002,),  # rad: a fifth of the 0.01 that matters, as the peg's position channel
    # kp = ki = 8: the discrete closed loop's spectral radius (dt = 0.01) at most 0.989 over the training
    # inertias, 1.003 at the shifted distribution's extreme (heavy, little friction, slow actuator); docs/tasks.md
    pi_gains={"kp": (8.0,), "ki": (8.0,), "bias": (0.0,)}))
