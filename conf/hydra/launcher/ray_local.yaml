# Ray (pip install -e ".[ray]"): python train.py -m hydra/launcher=ray_local seed=0,1,2
# With init.address null, Ray starts on this machine. The same sweep on an existing Ray cluster: add
# hydra.launcher.ray.init.address=auto (run from a node of the cluster) or =ray://<head>:10001 (Ray Client).
defaults:
  - ray
ray:
  init:
    address: null
  remote:
    num_cpus: 1  # CPUs Ray reserves per run; pair it with threads=<same> so torch uses no more
