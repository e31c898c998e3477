# C-PPO with the integral ratio learned (issue 33's wider certified set; docs/cppo-variants.md): lam_c, fixed at the
# nominal 1/(tau_c - dt) in cppo, is a parameter per channel within lam_range x the nominal, starting at the
# nominal (the policy at initialisation is cppo's), so the integral gain du/dsigma = lam du/de is no longer tied to
# the proportional one. The frozen-Jury limit is taken at the range's largest lam; a slope that varies with the
# state at a lam off the nominal is certified by the LMI (peglab.stability.lmi.certify_lam_range), checked when
# the config is validated (needs cvxpy: pip install 'peglab[certify]').
defaults:
  - cppo
  - _self_

name: cppo_lam
constraint:
  lam_range: [0.1, 1.2]  # a tenth of the nominal integral ratio to 1.2x; from ~1.4x up some K_sur has no metric
