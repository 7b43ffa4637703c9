# Figure 1 is not legible from the text: assumption A5. Leader -> 1 and 3; 1 -> 2; 2 -> 3.
# edges are [receiver i, sender j, a_ij]; pins are b_i.
kind: edges
n_agents: 3
edges: [[2, 1, 1.0], [3, 2, 1.0]]
pins: [1.0, 0.0, 1.0]
