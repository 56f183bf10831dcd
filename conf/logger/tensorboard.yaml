defaults:
  - logger_schema
