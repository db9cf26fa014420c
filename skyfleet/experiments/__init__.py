"""`skyfleet experiment`: the paper's evaluation as jobs, run over seeds, summed up with
Student-t intervals and written as CSV, markdown and PNG plots.

- `jobs`: what an experiment is (the table `EXPERIMENTS`), its jobs — one `run_episode` of one
  (scheme, scenario point, seed) each, or one training run of one (learned scheme, seed) for
  `convergence` — and `run_job`, which a worker process runs;
- `executor`: runs the jobs in this process, over a local process pool or as Ray tasks (a local
  instance or a cluster), results in job order;
- `stats`: mean ± 95 % CI (t-interval over seeds) per scheme, point and metric, and the
  paired differences of skychain against each other scheme over the same seeds;
- `outputs`: the CSV (one row per job), the markdown table, the plots and the JSON summary;
  `curves`: the same for `convergence` (training logs, curves with bands over seeds).

It imports numpy, scipy and the fast path; matplotlib only when plots are written; torch only
in a convergence job, which trains (learned schemes act through the numpy runtime).
"""

from skyfleet.experiments.jobs import EXPERIMENTS, Job, Plan, plan_experiment, run_job

__all__ = ["EXPERIMENTS", "Job", "Plan", "plan_experiment", "run_job"]
