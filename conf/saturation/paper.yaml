# Asymmetric limits of eq. (2): not given by the paper (assumption A6). Chosen below the
# peak torque demand (about 21.5 N m for the default pendulum) so that the input saturates
# around t = 6.4-8.7 s and 13.3 s as in Figure 3, besides the start-up at t = 0.
u_min: -20.0
u_max: 20.0
