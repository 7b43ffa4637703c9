# @package _global_
# The paper scenario without input limits (engine cross-checks against solve_ivp).
defaults:
  - override /saturation: none
scenario:
  name: unsaturated
  initial_states: [[0.9, 0.1], [0.8, 0.1], [0.95, 0.05]]
