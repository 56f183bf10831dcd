# Ray (pip install hydra-ray-launcher): python train.py -m hydra/launcher=ray_local ...
defaults:
  - ray
ray:
  remote:
    num_cpus: 2
