# An example SLURM launcher: `python train.py -m hydra/launcher=slurm seed=range(10) ...`.
# Every key of Hydra's submitit_slurm launcher can be overridden on the command line, e.g.
# hydra.launcher.partition=gpu hydra.launcher.gpus_per_node=1 runtime.device=cuda.
defaults:
  - submitit_slurm

partition: cpu            # your cluster's partition
timeout_min: 120          # wall-clock limit of one job
cpus_per_task: 2          # one job: the env and learner use runtime.threads of them
gpus_per_node: 0          # 1 with runtime.device=cuda
mem_gb: 8
nodes: 1
tasks_per_node: 1
array_parallelism: 64     # jobs of the array running at once
signal_delay_s: 120       # SIGUSR2 this long before the time limit: the run checkpoints and stops
max_num_timeout: 3        # requeues after a timeout or preemption; the job resumes its run
