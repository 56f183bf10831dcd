defaults:
  - wind_schema
  - _self_
mode: none
max: 0.0
