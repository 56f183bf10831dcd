# A tiny scenario for end-to-end tests: 4 clusters, 10 decisions of 10 s (with experiment=tiny: 3 aircraft).
defaults:
  - paper
  - _self_
clusters: 4
dt: 10.0
neighbors: 2
