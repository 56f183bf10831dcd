defaults:
  - logger_schema
backend: csv
