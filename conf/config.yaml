# Main config of every stage. Groups mirror stppc.config.schema.StppcConfig.
defaults:
  - stppc_schema
  - plant: pendulum
  - topology: paper
  - leader: paper
  - disturbance: paper
  - saturation: paper
  - controller: stppc
  - solver: rk4
  - scenario: paper
  # ablation switches (null: keep the controller's own setting)
  - observer: null
  - aux: null
  - shift: null
  - override hydra/job_logging: stdout
  - _self_

# Where the stage writes; by default Hydra's run or job directory.
out_dir: ${hydra:runtime.output_dir}
force: false

hydra:
  run:
    dir: outputs/${hydra:job.name}/${now:%Y-%m-%d_%H-%M-%S.%f}
  sweep:
    dir: multirun/${hydra.job.name}/${now:%Y-%m-%d_%H-%M-%S.%f}
    subdir: ${hydra:job.num}
  output_subdir: null
  job:
    chdir: false
  # multirun: export the launcher's env_set to workers, progress bar, <sweep dir>/catalog.parquet
  callbacks:
    tracking:
      _target_: pipelines.common.SweepTracking
      catalog: catalog.parquet
