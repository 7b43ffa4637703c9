# Ablation stage (python -m pipelines.ablate): the main config, with one directory per job named
# after the job's overrides, and the summary callback.
#   multirun:  python -m pipelines.ablate -m observer=on,off aux=on,off shift=on,off
#              (each job -> <sweep dir>/<overrides>/; at the end <sweep dir>/ablation_summary.parquet)
#   single:    python -m pipelines.ablate out_dir=DIR
#              (runs stppc.analysis.ablation.STANDARD_SET as Hydra multiruns into DIR, then aggregates)
defaults:
  - config
  - _self_

hydra:
  sweep:
    subdir: ${hydra:job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [out_dir, force]
  callbacks:
    ablation_summary:
      _target_: pipelines.ablate.AblationSummary
