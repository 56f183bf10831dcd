# One random wind vector per episode, speed uniform in [0, max].
defaults:
  - gusty
  - _self_
mode: constant
