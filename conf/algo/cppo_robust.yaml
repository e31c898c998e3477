# C-PPO certified for the whole shifted test range (tau +-50 %, K_sur up to 62): an ablation (docs/protocol.md).
# The certified limits there are 20.36 (x) and 0.0574 (f); the rounded bounds used here, [0.5, 20] and
# [0.01, 0.0557], correspond to theta = 0.982 and 0.971; we keep those margins.
defaults:
  - cppo
  - _self_

name: cppo_robust
constraint:
  certify_for: shifted
  theta: [0.982, 0.971]  # h_hi = 19.99 (x), 0.0557 (f)
