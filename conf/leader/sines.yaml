# A sum of sinusoids (stppc.model.leader, kind sines): the paper's 1.5 sin(0.5 t) with a
# faster, smaller harmonic on top, y_0 = 1.5 sin(0.5 t) + 0.3 sin(1.5 t + 0.5). Not in the paper.
kind: sines
terms:
  - {amplitude: 1.5, omega: 0.5, phase: 0.0}
  - {amplitude: 0.3, omega: 1.5, phase: 0.5}
offset: 0.0
