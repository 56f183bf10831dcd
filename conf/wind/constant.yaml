# One random wind vector per episode, speed uniform in [0, max].
defaults:
  - wind_schema
  - _self_
mode: constant
