# External disturbances d_{i,j}(t): not given by the paper (assumption A4). Smooth, bounded,
# with bounded derivative (Assumption 2), small against the torque demand.
components:
  - {agent: all, j: 1, kind: sine, amplitude: 0.1, omega: 1.0, phase: 0.0}
  - {agent: all, j: 2, kind: sine, amplitude: 0.5, omega: 2.0, phase: 0.0}
