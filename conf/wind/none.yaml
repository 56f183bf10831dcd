defaults:
  - gusty
  - _self_
mode: none
max: 0.0
