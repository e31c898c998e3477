# peglab: one training cell = env + algo + net + scale + seed. Any key below can be overridden on the command
# line (`python -m peglab algo=ppo net=64 seed=3 env.num_envs=8`); `-m` sweeps (`-m seed=0,1 net=16,32`).
# Types live in peglab/config.py (RunConfig); a typo'd key or a wrong type fails when the config is composed.
defaults:
  - peglab_schema  # the typed schema, registered by peglab.cli
  - env: peg
  - algo: ppo_tc
  - net: "32"
  - scale: tiny
  - speedups: fast  # every speed-up on | plain: every one off (conf/speedups/; peglab/runtime/speedups.py)
  - _self_
  - experiment: null  # a preset (conf/experiment/*.yaml) applied over everything above

job: cell  # cell: train (algo=pi: only evaluate) one cell | generalize: evaluate a trained cell's checkpoint on the
  # shifted distribution (experiment=generalization sets it) | landscape: experiment=landscape sets it
seed: 0  # training seed: network init, exploration noise, minibatch order and the training trajectories | a list
  # ([0,1,2]): a replicate group, every seed's cell trained side by side in one process (peglab/learning/replicas.py),
  # each seed from its own generators; the presets set it to scale.seeds (there is no `seeds` key)
eval_seed: 1000000000  # evaluation trajectories, disjoint from every training seed; the shifted test uses eval_seed + 1
final_window: 5  # final error = mean of ||e_k|| over the last this-many steps of a test trajectory (docs/protocol.md)
device: cpu  # cpu, cuda or cuda:N
threads: auto  # torch threads of a job (a cell or a replicate group) | auto: its share of the cores (all for a lone
  # job, 1 each with as many jobs as cores in parallel, read from the launcher) for training and the audit from width
  # 128 on and for evaluation rollouts from 1000 test trajectories on, else 1 (smaller ops gain nothing from a second
  # thread) | N: N threads throughout | 0: torch's default (peglab.runtime.threads; docs/performance.md)
compile: auto  # torch.compile the PPO update and the evaluation rollout (peglab/runtime/compiling.py):
  # auto: training runs of >= 500 episodes, evaluation-only jobs (PI, generalize, peglab evaluate) of >= 4000 x 8000
  # trajectory-steps (never at scale=tiny) | true | false. Same functions, another float order; each process
  # compiles once (its cost: docs/performance.md)
name: default  # the folder under out_dir that holds this run's cells
out_dir: outputs  # root of all cell folders
logger: none  # none | csv | tensorboard | wandb (offline): mirrors the training curve; the cell files stay the truth
progress: auto  # auto (a bar on a terminal, log lines otherwise) | bar | log | none
objective: eval_return/train  # what a cell returns to an optimising sweeper (hydra/sweeper=optuna, README): the last
  # mark's eval_return/<dist> (maximise) or frac_final_error_gt_0.4|0.2/<dist> (minimise), or
  # train_return_last_10pct; a replicate group's mean over its seeds (peglab/cells/objective.py)
restart: false  # true: a cell folder holding another config is moved aside (<folder>.replaced-<time>) and rerun
audit:  # the stability audit at every evaluation mark (docs/protocol.md; peglab/stability/audit.py)
  samples: 20000  # (mu, goal) draws, one sampled state each
  contact_fraction: 0.5  # share of sampled states in contact
  x_spread: 0.05  # sampled positions x = x_d + U[-x_spread, x_spread]
  force_min: -3.0  # in-contact states have a contact force uniform in [force_min, 0)
  sigma_spread: [0.001, 0.0005]  # sampled sigma = sigma* (the goal equilibrium's) + U[-spread, spread] per channel
  newton_iters: 50  # damped-Newton iterations: pi(0, sigma*) = u*, and the closed loop's equilibrium per draw
  newton_tol: 1.0e-4  # ||pi(0, sigma*) - u*|| below this counts as an equilibrium
  rho_tol: 1.0e-9  # rho(J*) > 1 + rho_tol counts as unstable
  cert_rtol: 1.0e-4  # relative tolerance of the certified-set checks (float32 Jacobians)
  distributions: [train, shifted]  # audited distributions
landscape:  # job=landscape (experiment=landscape): the PI force-gain grid of the paper's Fig. 1(a)
  p_range: [0.0, 0.6]  # proportional force gain du_z/de_f
  q_range: [5.0, 400.0]  # integral force gain du_z/dsigma_f (> 0: a negative one drifts)
  n_p: 25  # grid points in p: one batched simulation per q holds all of them
  n_q: 21  # grid rows (values of q)
  trajectories: 64  # training-distribution trajectories per grid point (the same draws for every point)

hydra:
  run:  # one cell: outputs/<name>/<scale>/<algo>-net<actor>c<critic>-seed<seed>[-<overrides>], no timestamps; the
    # suffix names what differs from the groups' defaults (peglab/cells/identity.py), so every sweep gives distinct
    # cells
    dir: ${peglab_out:${out_dir}}/${peglab_name:${name}}/${scale.name}/${peglab_cell:}
  sweep:  # -m: one folder per sweep, one subfolder per cell, named as above
    dir: ${peglab_out:${out_dir}}/${peglab_name:${name}}/${scale.name}
    subdir: ${peglab_cell:}
  callbacks:
    sweep_status:  # records each sweep under <sweep dir>/sweeps/, prints its status table at the end (exit 1
      _target_: peglab.cli.sweep.SweepStatus  # unless every cell is done); python -m peglab.status reads it
  job_logging:  # every line names its cell (peglab/runtime/logs.py); the file handler fills the cell's peglab.log
    formatters:
      simple:
        format: "[%(asctime)s][%(cell)s][%(levelname)s] %(message)s"
    filters:
      cell: {"()": peglab.runtime.logs.CellFilter}
      console: {"()": peglab.runtime.logs.ConsoleFilter}
    handlers:
      console: {filters: [console], stream: "ext://sys.stderr"}
      file: {filters: [cell]}
  job:
    name: peglab
    chdir: false  # cells write to their folder by explicit path; the working directory never changes
  output_subdir: .hydra  # Hydra's own record of the composed config and overrides, inside the cell folder
  help:  # `peglab --help` is peglab/cli/help.py's (the groups, every key's default and YAML comment, the
    # subcommands, examples) between this header and footer; the template is Hydra's, for its entry point alone
    app_name: peglab
    header: |
      peglab: reproduce "Example When Local Optimal Policies Contain Unstable Control" (Song, Slotine, Pham).
      Trains and evaluates one cell (env + algo + net + scale + seed); -m sweeps. Override any key: key=value.
    footer: |
      README.md: installing, the presets, a sweep end to end; docs/outputs.md: the files each cell writes.
      python -m peglab is the same command; peglab help lists the subcommands.
    template: |-
      ${hydra.help.header}
      == Configuration groups ==
      $APP_CONFIG_GROUPS

      Every key with its default and comment: peglab --help. The composed config: peglab --cfg job.
      ${hydra.help.footer}
