# y_0 = 1.5 sin(0.5 t), Section 4.
kind: sine
amplitude: 1.5
omega: 0.5
phase: 0.0
offset: 0.0
