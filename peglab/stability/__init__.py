"""Stability analysis of the peg task's closed loop (docs/protocol.md, docs/cppo-variants.md), apart from training.

- `boundaries`: analytic stability boundaries (the paper's examples, per-channel P and PI Jury regions);
- `jacobian`: the exact 4x4 discrete closed-loop Jacobian for a given policy Jacobian;
- `bounds`: C-PPO's certified slope bounds, computed from the config;
- `goal`: the goal as an equilibrium (the integral state at which a policy commands the goal's input);
- `equilibrium`: the closed loop's own equilibrium near the goal, its kind and the final error it predicts;
- `audit`: the stability audit of any policy with a mean action;
- `lmi`: an optional common-metric certificate (needs the `certify` extra, cvxpy).
"""
