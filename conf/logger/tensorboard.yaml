defaults:
  - logger_schema
backend: tensorboard
