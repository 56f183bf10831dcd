defaults:
  - logger_schema
backend: none
