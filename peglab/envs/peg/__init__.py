"""The paper's peg-touching task (its V-A; docs/protocol.md): a peg's position x and height z, each a first-order
lag of its command, pressed on a surface of varying stiffness K_sur; the error is the position's and the contact
force's, e = [x_d - x, f_d - f]. Its schema and checks (config.py) are torch-free; its physics is sim.py."""

from peglab.envs.peg.config import PegConfig, validate
from peglab.envs.registry import Task, register

PARAMS = ("tau_x", "tau_z", "K1", "K2", "K_sur")  # a trajectory's mu
GOALS = ("x_d", "f_d")
INITS = ("x0", "z0")

PEG = register(Task(
    "peg", config=PegConfig, sim="peglab.envs.peg.sim:PegSim", channels=("x", "f"),
    meanings=("position", "force"), outputs=("x", "z"), actions=2,
    params=PARAMS, goals=GOALS, inits=INITS, validate=validate, error_key="error", integral_key="error_integral",
    certifies=("constraint",), local_audit="peglab.envs.peg.audit:near_goal",
    # ki_c = lam_c kp_c with lam_c = 1/(tau_c - dt) (a pole-zero cancellation), which makes the auxiliary error
    # r_c = e_c + lam_c sigma_c contract by |1 - kappa kp_c dt/(tau_c - dt)| per step. Position: kp_x = 10 gives
    # 0.52. Force: kp_f = 0.125 gives 0.97 at K_sur = 1 and 0.03 at K_sur = 31, stable up to K_sur = 64 at the
    # nominal tau_z (with tau_z halved, up to K_sur = 28: some of the shifted range is unstable)
    pi_gains={"kp": (10.0, 0.125), "ki": (239.8, 15.625), "bias": (2.0, 0.0)},
    # 0.002 is a fifth of the 0.01 position error that matters; 0.02 is 1% of the largest |f_d| (2) and a fifth
    # of the smallest (0.1): oscillations above ~0.0028 / ~0.028 of amplitude, trends of 0.001 m/s, 0.01 N/s
    # over a window of 1000 steps at dt = 0.002
    tail_scales=(0.002, 0.02)))
