# @package _global_
episodes: 3000  # Table 1: number of training episodes
