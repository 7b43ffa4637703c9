# Scalable topology for benchmarks: leader -> 1 -> 2 -> ... -> N plus random chords.
kind: ring
n_agents: 30
n_chords: 3
seed: 0
edges: []
pins: []
