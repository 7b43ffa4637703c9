# Each job in its own local process through submitit, as on a cluster but on this machine:
#   python -m pipelines.simulate -m hydra/launcher=submitit_local saturation.u_max=18,20,25,30
# submitit starts every job of the sweep at once; its logs go to <sweep dir>/.submitit/.
# Fields: hydra_submitit_launcher.config.LocalQueueConf
defaults:
  - /hydra/job_env: one_thread
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 60
cpus_per_task: 1
gpus_per_node: 0
tasks_per_node: 1
mem_gb: 2
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
