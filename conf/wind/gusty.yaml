# Mean wind plus travelling Fourier gusts, |w| <= max (paper Sec. 5: random wind up to 30 m/s).
defaults:
  - wind_schema
