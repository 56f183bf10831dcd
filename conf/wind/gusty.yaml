# Mean wind plus travelling Fourier gusts, |w| <= max (paper Sec. 5: random wind up to 30 m/s).
defaults:
  - wind_schema
mode: gusty
max: 30.0
gust_fraction: 0.4
modes: 6
wavelength_km: [5.0, 50.0]
period_s: [20.0, 200.0]
