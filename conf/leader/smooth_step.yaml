# A smooth step (stppc.model.leader, kind smooth_step): from 0 to 1 rad, centred at t = 5 s,
# y_0 = offset + height (1 + tanh((t - t_step) / tau)) / 2, about 4 tau = 4 s wide. Not in the
# paper.
kind: smooth_step
offset: 0.0
height: 1.0
t_step: 5.0
tau: 1.0
