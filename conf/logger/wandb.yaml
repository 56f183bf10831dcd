# Written offline into the run directory; never touches the network (WANDB_MODE=offline).
defaults:
  - logger_schema
backend: wandb
