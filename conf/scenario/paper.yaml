# @package _global_
# Section 4 scenario: initial states from the paper; plant, graph, disturbances and limits are
# the documented assumptions selected by the defaults list of config.yaml.
scenario:
  name: paper
  initial_states: [[0.9, 0.1], [0.8, 0.1], [0.95, 0.05]]
