# The same sweep on a SLURM cluster, one array task per job (run from a login node that has
# sbatch, in a clone on a file system the compute nodes share):
#   python -m pipelines.simulate -m hydra/launcher=submitit_slurm \
#       hydra.launcher.partition=short hydra.launcher.timeout_min=20 \
#       hydra.sweep.dir=multirun/my_sweep saturation.u_max=18,20,25,30
# The submitting process waits for the jobs (run it under tmux, screen or nohup); if it dies,
# rerun the same command: finished jobs are reused, only the missing ones compute.
# Fields: hydra_submitit_launcher.config.SlurmQueueConf; an sbatch flag without a field goes in
# additional_parameters, e.g. +hydra.launcher.additional_parameters.mail-type=END.
defaults:
  - /hydra/job_env: one_thread
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
partition: null           # null: the cluster's default partition
timeout_min: 30           # wall-time limit of one job in minutes (a 20 s paper run takes < 2 s)
cpus_per_task: 1          # one core: BLAS and numba run one thread (hydra/job_env/one_thread)
mem_gb: 2
nodes: 1
tasks_per_node: 1
gpus_per_node: null
array_parallelism: 64     # at most this many array tasks run at once
name: ${hydra.job.name}
stderr_to_stdout: false
qos: null
comment: null
constraint: null
exclude: null
gres: null
cpus_per_gpu: null
gpus_per_task: null
mem_per_gpu: null
mem_per_cpu: null
account: null
signal_delay_s: 120
max_num_timeout: 0
additional_parameters: {}
# shell lines each job runs before python; sbatch also passes on the submitting shell's
# environment, to which SweepTracking has already added hydra.job.env_set
setup:
  - export OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1 NUMBA_NUM_THREADS=1
  - export NUMBA_CACHE_DIR=${hydra.job.env_set.NUMBA_CACHE_DIR}
