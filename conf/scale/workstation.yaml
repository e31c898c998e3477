# workstation: the overfitting preset (the paper's V-E-3) on one CPU machine. The paper's claims sit early in
# training (PPO at 3x256 rises to ~-100, then collapses near episode 2000; C-PPO at 3x512/3x32 learns), so 3000
# episodes decide them; the stability test at four marks around the collapse and at the end, the audit at each,
# and the policy of every 250 episodes kept as a checkpoint (a later audit or evaluation needs no retraining).
# `make reproduce-paper SCALE=workstation` runs the arms below in the order they decide a claim, a wide arm's seeds
# one process each (a replicate group gains nothing at these widths); the measured cost and the report are in
# docs/results/overfitting-workstation/.
name: workstation
episodes: 3000
checkpoint_marks: [250, 500, 750, 1000, 1250, 1500, 1750, 2000, 2250, 2500, 2750, 3000]  # resume points
eval_marks: [1000, 1500, 2000, 3000]  # before, around and after the paper's collapse, and the end
eval_trajectories: 1000  # test trajectories per evaluation (8000 steps each): fractions resolve to 0.1%
eval_distributions: [train]
seeds: [0, 1, 2]
generalization_episode: 3000  # experiment=generalization evaluates this checkpoint (not run at this scale)
failure_window: 1000  # tail steps (2 s) kept per test trajectory to classify its failure
presets: [overfitting]  # what `make reproduce-paper SCALE=workstation` runs
arms: [ppo_tc:256, ppo_tc:32, cppo:512c32@0+1, cppo:32, cppo:512c32@2, ppo_tc:512c32@0, cppo:512@0,
       ppo_tc:512c32@1+2, cppo:512@1+2]
  # of the overfitting grid, in the order they run: PPO 3x256 (collapses?) and its 3x32 control, C-PPO 3x512/3x32
  # (learns?) with its control before its third seed (its verdict needs the control), then one seed each of PPO
  # 3x512/3x32 (fails?) and C-PPO 3x512/3x512 (unstable?), the costliest, before either arm's others: every claim
  # has a seed first (`@seeds`: the seeds an entry trains)
