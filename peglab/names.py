"""Names of the cell files, their columns and their metrics: shared by writers, the aggregator and figures.

Torch-free on purpose, so that the aggregator can import it without importing torch.
"""

# ---- cell files (see docs/outputs.md)
CONFIG_FILE = "config.yaml"  # the resolved config of the cell
PROVENANCE_FILE = "provenance.json"  # git SHA, versions, device, times, status
CURVE_FILE = "curve.csv"  # tidy training curve: one row per (iteration, metric)
EVAL_FILE = "eval.csv"  # one row per evaluated trajectory
AUDIT_FILE = "audit.csv"  # stability-audit fractions per evaluation mark and distribution
SUMMARY_FILE = "summary.json"  # headline numbers of a finished cell
CHECKPOINT_DIR = "checkpoints"  # ep<episodes>-it<iteration>.pt at checkpoint marks, the end and interruptions
DONE_FILE = "DONE"  # written last, atomically: the cell is complete
LOCK_FILE = ".lock"  # flock-ed while a process runs the cell
EVALUATIONS_DIR = "evaluations"  # `peglab evaluate`: <distribution>-ep<episodes>-n<trajectories>/ (jobs/evaluate.py)


def cell_name(algo: str, actor: int, critic: int, seed: int) -> str:
    """A training cell's folder under outputs/<name>/<scale>/ (conf/config.yaml's hydra.sweep.subdir)."""
    return f"{algo}-net{actor}c{critic}-seed{seed}"


# ---- the jobs a config runs (its `job`; peglab.config.Job is built from them, peglab.jobs runs them)
JOB_CELL = "cell"  # train a cell (or evaluate an untrained policy: the PI baseline)
JOB_LANDSCAPE = "landscape"  # the PI force-gain grid of Fig. 1(a)
JOB_GENERALIZE = "generalize"  # evaluate a trained cell's checkpoint on the shifted distribution
JOBS = (JOB_CELL, JOB_LANDSCAPE, JOB_GENERALIZE)

GENERALIZATION_DIR = "generalization"  # experiment=generalization's folders: <sweep dir>/generalization/<cell>
SWEEPS_DIR = "sweeps"  # under a sweep dir: one record per launched sweep definition (peglab.cli.sweep writes them,
# the aggregator reads them: peglab.aggregate.sweep_kind)

# ---- statuses recorded in provenance.json
RUNNING, DONE, FAILED, INTERRUPTED = "running", "done", "failed", "interrupted"
PROVENANCE_ERROR = "error"  # provenance.json's field holding a failed or interrupted run's error message
PENDING = "pending"  # no run has started in the folder (CellFiles.status; peglab status: no folder yet too)

# ---- trajectory parameters, goals and initial states (columns of eval.csv): each task's (peglab.envs `Task`)

# ---- curve.csv: columns and metric names
CURVE_COLUMNS = ("iteration", "frames", "episodes", "metric", "value")
TRAIN_RETURN = "train_return"  # one row per finished training episode, `episodes` = that episode's number
# per collector batch (the batch's envs finish their episodes at the same frame): the mean and the spread (population
# standard deviation) of the returns of the episodes it finished, at the batch's frames and the episodes then reached;
# the loggers and the figures use these, one step per batch
TRAIN_RETURN_MEAN = "train_return_mean"
TRAIN_RETURN_STD = "train_return_std"
# a cell's training return at its start and at its end (summary.json; cells.csv, results.csv and arms.csv carry the
# last): the mean TRAIN_RETURN over its first / last tenth of episodes (`tenth`)
TRAIN_RETURN_FIRST = "train_return_first_10pct"
TRAIN_RETURN_LAST = "train_return_last_10pct"


def tenth(episodes: int) -> int:
    """How many episodes a cell's first or last 10% of training returns averages: a tenth, at least one."""
    return max(1, episodes // 10)


LOSS_OBJECTIVE = "loss_objective"  # per iteration: means over the update's minibatches
LOSS_CRITIC = "loss_critic"
LOSS_ENTROPY = "loss_entropy"
KL_APPROX = "kl_approx"
CLIP_FRACTION = "clip_fraction"
GRAD_NORM = "grad_norm"
ACTION_STD = "action_std"  # exp(log_std), mean over the two action dims
EVAL_RETURN = "eval_return"  # per evaluation mark and distribution: mean deterministic return, first 4000 steps
FRAC_ERR_GT_04 = "frac_final_error_gt_0.4"
FRAC_ERR_GT_02 = "frac_final_error_gt_0.2"
ERROR_THRESHOLDS = {FRAC_ERR_GT_04: 0.4, FRAC_ERR_GT_02: 0.2}

# ---- eval.csv: columns
EVAL_MARK = "mark"  # training episodes at evaluation
DISTRIBUTION = "distribution"  # train or shifted
TRAJ = "traj"  # trajectory index within the evaluation batch
FINAL_ERROR = "final_error"  # mean over the final window of ||e_k||_2


def final_error(channel: str) -> str:
    """eval.csv's mean over the final window of |e_channel| (one column per channel of the task's error)."""
    return f"final_e_{channel}"


def final_output(output: str) -> str:
    """eval.csv's value of the plant's output where the trajectory ends (a failure at a box edge?)."""
    return f"final_{output}"


FINAL_E_X, FINAL_E_F = final_error("x"), final_error("f")  # the peg's channels: its report's position and force
RETURN_TRAIN_HORIZON = "return_train_horizon"  # sum of rewards over the first train_horizon steps
RETURN = "return"  # sum of rewards over the whole test horizon
FAILURE_CLASSES = ("oscillating", "drifting", "stuck")  # peglab.evaluation.failures classifies a failing tail
FAILURE_CLASS = "failure_class"  # oscillating | drifting | stuck, from the tail (peglab.evaluation.failures); for a
# trajectory that settled it reads stuck (at ~zero error): count it only where final_error is above the threshold
# the audit's prediction of the same trajectory from its (mu, goal) alone (peglab.stability.equilibrium): the closed
# loop's equilibrium near the goal, its kind (stable | windup | cycle | oscillating | drifting | none), the spectral
# radius of the closed loop there, and the final error it predicts (||e|| where it settles, a period-2 cycle's mean
# ||e||, inf otherwise)
PRED_ERROR = "predicted_error"
PRED_KIND = "predicted_equilibrium"
PRED_RHO = "predicted_rho"
PREDICTION_COLUMNS = (PRED_ERROR, PRED_KIND, PRED_RHO)
FINAL_X, FINAL_Z = final_output("x"), final_output("z")  # the peg's outputs where a trajectory ends


def eval_metrics(task) -> tuple[str, ...]:
    """A task's per-trajectory metrics (eval.csv): the final error, its channels', the two returns."""
    return (FINAL_ERROR, *(final_error(c) for c in task.channels), RETURN_TRAIN_HORIZON, RETURN)


def added_eval_columns(task) -> tuple[str, ...]:
    """eval.csv's last columns, which came in a later peglab: a file written before them reads them empty."""
    return (*(final_output(o) for o in task.outputs), *PREDICTION_COLUMNS)


def eval_columns(task) -> tuple[str, ...]:
    """eval.csv's header for a task (`peglab.envs.Task`): one row per test trajectory."""
    return (EVAL_MARK, DISTRIBUTION, TRAJ, *eval_metrics(task), *task.columns(), FAILURE_CLASS,
            *added_eval_columns(task))

# ---- audit.csv: columns and metric names (AUDIT_METRICS, in the order audit.csv writes them)
AUDIT_COLUMNS = (EVAL_MARK, DISTRIBUTION, "metric", "value", "n")
# what each audit fraction counts, in one line (docs/protocol.md, "The stability audit", says why each is computed)
AUDIT_MEANINGS = {
    "pred_gt_0.2": "draws whose predicted final error exceeds 0.2: the error at the closed loop's own equilibrium "
                   "near the goal where it settles (or its period-2 cycle's); unstable or none found counts as a "
                   "failure",
    "pred_gt_0.4": "the same above 0.4",
    "eq_windup": "draws with no equilibrium: the integral winds up and the loop's fast part follows it (its error "
                 "where the wind-up has brought it by the test's end is the prediction)",
    "eq_missing": "draws where no integral state makes the policy command the goal's input: no equilibrium at "
                  "the goal itself (a steady error, however small, or a drift)",
    "eq_unstable": "draws whose goal equilibrium is unstable (spectral radius > 1): a trajectory cannot settle there",
    "eq_unstable_osc": "of eq_unstable, the leading eigenvalue negative or complex: an oscillation",
    "eq_unstable_drift": "of eq_unstable, the leading eigenvalue real and > 1: a drift",
    "frozen_unstable_contact": "in-contact states with no command clipped where the frozen closed loop has spectral "
                               "radius >= 1 (neither necessary nor sufficient for a failure)",
    "jury_violation_x": "those in-contact states where the position channel fails the Jury conditions",
    "jury_violation_f": "those in-contact states where the force channel fails the Jury conditions",
    "not_certified": "draws whose policy Jacobian leaves C-PPO's certified set: 100% for any unconstrained network "
                     "by its structure, 0% for C-PPO by construction",
}
AUDIT_METRICS = tuple(AUDIT_MEANINGS)  # what peglab.stability.audit computes, each cell's audit.csv rows
# the audit's fractions a cell's summary prints (a cell audited before the predictions has no pred_gt_*)
AUDIT_SHOWN = ("pred_gt_0.2", "pred_gt_0.4", "eq_missing", "eq_unstable", "not_certified")
_NO_CONTACT = "n/a: no sampled state was in contact with no command clipped"
AUDIT_NAN = {"frozen_unstable_contact": _NO_CONTACT, "jury_violation_x": _NO_CONTACT,
             "jury_violation_f": _NO_CONTACT}  # why a fraction has nothing to count (any other: no draws)
AUDIT_DOC = "docs/protocol.md, 'The stability audit'"

# ---- the landscape job (experiment=landscape) and its figure
LANDSCAPE_POINTS_FILE = "landscape_points.csv"  # raw grid: p, q, trajectories, mean_return, fractions
LANDSCAPE_FILE = "landscape.csv"  # the grid behind the figure, with the analytic stability flags
LANDSCAPE_FIG_PNG = "landscape.png"
LANDSCAPE_FIG_PDF = "landscape.pdf"

# ---- the aggregator
CELLS_FILE = "cells.csv"  # one row per cell found under the aggregated folder, with its status

# ---- the unconstrained networks' initialisation schemes (net.init; peglab.learning.nets.init_mlp)
NET_INITS = ("orthogonal", "torch_default")  # baselines PPO2's ortho_init, or PyTorch's nn.Linear default
KNOBS_FILE = "knobs.csv"  # in a sweep folder: `peglab knobs` writes it, the aggregator draws it
PI_SOURCE = "pi"  # the PI baseline's label as an arm and as the source of audit rows

# peglab returns (issue 33): the return's four parts (<= 0) and the settling thresholds (peglab.evaluation.returns
# writes them, peglab.aggregate.returns reads them)
RETURN_PARTS = ("error_transient", "error_steady", "du_transient", "du_steady")
SETTLE_THRESHOLDS = (0.2, 0.05)
SETTLE_COLUMNS = tuple(f"settle_{thr}" for thr in SETTLE_THRESHOLDS)
