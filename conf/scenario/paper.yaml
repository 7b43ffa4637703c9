# @package _global_
# Section 4 scenario: initial states from the paper; plant, graph, disturbances and limits are
# the documented assumptions selected by the defaults list of config.yaml.
# For another number of followers give one [x_1, ..., x_n] per follower, or generate them:
# scenario.initial_states=spread (or spread:<seed>; stppc.config.scenario.spread_initial_states).
scenario:
  name: paper
  initial_states: [[0.9, 0.1], [0.8, 0.1], [0.95, 0.05]]
