# Local parallel jobs in loky worker processes, one job per core:
#   python -m pipelines.simulate -m hydra/launcher=joblib saturation.u_max=18,20,25,30
# More workers: hydra.launcher.n_jobs=4. Fields: hydra_joblib_launcher.config.JobLibLauncherConf
defaults:
  - /hydra/job_env: one_thread
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: 2
backend: null
prefer: processes
require: null
verbose: 0
timeout: null
pre_dispatch: 2*n_jobs
batch_size: auto
temp_folder: null
max_nbytes: null
mmap_mode: r
