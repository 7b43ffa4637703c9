# Frontier stage (python -m pipelines.frontier): where each controller design works, as a
# function of how far the input limits exceed the torque the leader demands. The scenario
# groups and the baseline are those of robustness.yaml (their values are the unknowns' defaults;
# the limits are set from the sampled margins), and frontier.unknowns is the robustness design's
# table of unknowns (conf/unknowns/robustness.yaml), sampled the same way.
# `make frontier` runs the full study (4096 points); `make reproduce` a reduced one
# (stppc.stages.provenance.REDUCED_FRONTIER).
defaults:
  - frontier_schema
  - plant: pendulum
  - topology: paper
  - leader: paper
  - disturbance: paper
  - saturation: paper
  - controller: stppc
  - controller@baseline: ptftc
  - solver: rk4
  - scenario: paper
  - unknowns@frontier.unknowns: robustness
  - observer: null
  - aux: null
  - shift: null
  - override hydra/job_logging: stdout
  - _self_

frontier:
  samples: 4096         # Sobol points (a power of two >= 16); 2^12 for make frontier
  seed: 20250817        # seed of the scrambled Sobol design
  chunk: 64             # points per chunk: one kernel batch (x6 designs), one stored result
  sample_dt: 0.01       # output sampling of the runs and grid of the peak demand (RK4 step: solver.dt)
  # u_max / peak demand and |u_min| / peak demand, each sampled uniformly in this range (two
  # margins: eq. 2 is asymmetric and the robustness design samples the limits apart); the
  # curves' axis is the binding one, min(u_max, |u_min|) / peak demand.
  margin: {low: 0.5, high: 3.0}
  # x_i(0) - (y_0(0), y_0'(0)) multiplied by this factor (1: the paper's initial states)
  initial_error_scale: {low: 0.25, high: 2.0}
  point_mass_inertia: true  # J = m l^2 for every sampled pendulum (assumption A2), as robustness
  # Entries replacing (by name) or added to frontier.unknowns, same format.
  parameters:
    d1_amplitude:
      register: A4
      key: disturbance.components.0.amplitude
      kind: uniform
      low: 0.0
      high: 0.5
      reason: >-
        As the robustness range (0-3x the A4 value), widened to 5x: the disturbance is an
        axis of the frontier, not only a nuisance.
    d2_amplitude:
      register: A4
      key: disturbance.components.1.amplitude
      kind: uniform
      low: 0.0
      high: 4.0
      reason: >-
        Input-channel disturbance of 0 to 8x the A4 value (0.5), up to about 18 % of the peak
        demand of the default pendulum: enough to move the frontier above margin 1.
    F_inf:
      register: stated
      key: controller.F_inf
      kind: loguniform
      low: 0.02
      high: 0.2
      reason: >-
        The steady-state bound of every design (0.05 in Section 4): from 0.4x to 4x, log-uniform
        (a tolerance); convergence is judged against each run's own F_inf.
  bins: 10              # equal-width bins of the margin axis for the binned fractions
  target: 0.95          # the probability whose margin frontier_margins.parquet gives
  confidence: 0.95
  ci_method: wilson     # wilson | exact (Clopper-Pearson), scipy.stats.binomtest
  interval: delta       # interval of the target margin: delta method on log(margin)
  feasibility_grid: 2001  # grid points of the funnel feasibility condition over [0, t_end]
  # Where the chunks run: local (this process) | dask (frontier.scheduler=tcp://host:8786,
  # or null: a LocalCluster of `workers` workers, processes or threads).
  runner: local
  scheduler: null
  workers: 2
  processes: true

out_dir: ${hydra:runtime.output_dir}
force: false

hydra:
  run:
    dir: outputs/${hydra:job.name}/${now:%Y-%m-%d_%H-%M-%S.%f}
  output_subdir: null
  job:
    chdir: false
