# A Slurm cluster (pip install hydra-submitit-launcher): python train.py -m hydra/launcher=slurm ...
defaults:
  - submitit_slurm
timeout_min: 120
cpus_per_task: 4
gpus_per_node: 0
tasks_per_node: 1
mem_gb: 16
nodes: 1
