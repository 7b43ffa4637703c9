# Asymmetric limits of eq. (2): not given by the paper (assumption A6). Chosen below the
# +-22.7 N m peak torque the leader demands of the default pendulum, and asymmetric (as eq. 2
# allows), so that after the start-up the input saturates in episodes at 6.4-8.7 s (lower
# limit) and 12.35-14.8 s (upper limit) for follower 1, where Figure 3's text reports
# saturation "at t = 7 s and t = 12 s". Symmetric +-20 N m gives 6.4 s and 13.3 s instead;
# an upper limit below about 17 N m makes the start-up saturation last into the first
# positive demand peak near 1 s.
u_min: -20.0
u_max: 17.5
