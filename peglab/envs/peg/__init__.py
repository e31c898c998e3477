"""The paper's peg-touching task (its V-A; docs/protocol.md): a peg's position x and height z, each a first-order
lag of its command, pressed on a surface of varying stiffness K_sur; the error is the position's and the contact
force's, e = [x_d - x, f_d - f]. Its schema and checks (config.py) are torch-free; its physics is sim.py."""

from peglab.envs.peg.config import PegConfig, validate
from peglab.envs.registry import Task, register

PARAMS = ("tau_x", "tau_z", "K1", "K2", "K_sur")  # a trajectory's mu
GOALS = ("x_d", "f_d")
INITS = ("x0", "z0")

PEG = register(Task(
    "peg", "peg touching a surface of varying stiffness: position and contact force (the paper's task)",
    config=PegConfig, sim="peglab.envs.peg.sim:PegSim", channels=("x", "f"), outputs=("x", "z"), actions=2,
    params=PARAMS, goals=GOALS, inits=INITS, validate=validate, certifies=("constraint",)))
